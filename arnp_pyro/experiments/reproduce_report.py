"""``report.md`` of ``arnp reproduce`` and ``arnp evaluate``: the metrics dict as markdown, one
section a function, every table through :func:`arnp_pyro.tables.markdown_table`."""

from __future__ import annotations

import json

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.inference.intent import intent_lines
from arnp_pyro.tables import coverage_ci, diff_ci, interval, markdown_table, num, paired_table

__all__ = ["write_report", "setting_note", "GROUP_TITLES"]

HORIZONS = ("1", "2", "3", "4")

GROUP_TITLES = {
    "crossing": "crossing (t0 in [-4 s, 0 s) of a change)",
    "before": "before (t0 < -4 s of a change)",
    "after": "after (t0 >= 0 of a change)",
    "keep": "lane keeping",
    "crossing_left": "crossing, left changes",
    "crossing_right": "crossing, right changes",
}


def _at(ph: dict, h: str, key: str):
    return ph.get(h, {}).get(key)


def _has_recalibration(r: dict) -> bool:
    """Whether a model's metrics hold any recalibrated calibration (evaluated runs may not)."""
    c = r.get("calibration", {})
    return bool(c.get("variance_scaled") or c.get("isotonic"))


def _has_training(r: dict) -> bool:
    """Whether a model's metrics say anything about its training (evaluated runs say nothing)."""
    t = r.get("training") or {}
    return any(t.get(k) is not None for k in ("seconds", "steps", "steps_per_second"))


def _paired_lines(pb: dict, intro: str) -> list[str]:
    return [intro, "", *paired_table(pb), ""]


def _stages(stages: dict | None) -> str:
    """`` (data 2.1 s, train_and_evaluate 130.0 s, ...)`` or nothing."""
    if not stages:
        return ""
    return " (" + ", ".join(f"{k.replace('_', ' ')} {v} s" for k, v in stages.items()) + ")"


def _settings_note(settings: dict) -> str:
    """The profile's model settings for the report (", model settings rkhs max_exact=1000");
    "" for none."""
    parts = [f"{m} {k}={v}" for m, kv in settings.items() for k, v in kv.items()]
    return f", model settings {', '.join(parts)}" if parts else ""


def setting_note(cfg, full: dict) -> str:
    """What a run of the quick size (``cfg.quick``) is and is not, and what the full one runs
    (``full``: its profile), for the report's preamble; "" for any other run."""
    if not cfg.quick:
        return ""
    return (
        f"**The quick setting** (`--quick`, what `make demo` runs): {cfg.n_scenarios} simulated "
        f"scenarios, {cfg.steps} SVI steps a model, {cfg.num_samples} predictive samples, "
        f"forecasts every {cfg.eval_t0_step_s:g} s, the data-efficiency curve at "
        f"{', '.join(map(str, cfg.data_efficiency))} scenarios ({cfg.data_efficiency_steps} "
        f"steps){_settings_note(cfg.model_settings)}. It shows that every section runs end "
        "to end; models this small and this "
        "briefly trained are not ranked by it (the neural processes are far from converged). "
        f"The full job (`arnp reproduce` without `--quick`: {full['n_scenarios']} scenarios, "
        f"{full['steps']} steps, {full['num_samples']} samples, forecasts every "
        f"{full['eval_t0_step_s']:g} s) is the paper-scale run; how ARNP compares with the "
        "linear floor as the simulated set grows (300 to 10 000 scenarios) is the learning "
        "curve of docs/results.md."
    )


def _preamble(metrics: dict, title: str) -> list[str]:
    d, task = metrics["data"], metrics["config"]
    return [
        f"# arnp-pyro: {title}",
        "",
        f"Data: {d['source']}; scenarios per split {d['scenarios']}; split seed "
        f"{d['split_seed']}. Created {metrics['created']}, {metrics['seconds']} s"
        + _stages(metrics.get("stage_seconds"))
        + ".",
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in metrics["versions"].items()),
        "",
        *([metrics["setting"], ""] if metrics.get("setting") else []),
        "Configuration: `" + json.dumps(metrics["config"]) + "`",
        "",
        f"Task: {task.get('history_s')} s of history (context), {task.get('horizon_s')} s of "
        "horizon (targets).",
        "",
    ]


def _main_tables(metrics: dict) -> list[str]:
    """The main table: forecasts whose horizon contains the crossing, per protocol."""
    lines = [
        "## Main table: the manoeuvre (forecasts whose horizon contains the crossing)",
        "",
        "Lateral errors in metres (prediction minus truth), NLL in nats per target point (both "
        "axes, all horizons), 90 % coverage of the central lateral interval at 3 s.",
        "",
    ]
    header = (
        "model",
        "lat RMSE 1 s",
        "2 s",
        "3 s",
        "4 s",
        "lat mean error 3 s / 4 s",
        "NLL",
        "cov90 lat 3 s",
    )
    for protocol, pm in metrics["protocols"].items():
        if "skipped" in pm or not pm["models"]:
            continue
        first = next(iter(pm["models"].values()))
        n = first.get("per_phase", {}).get("crossing", {}).get("trajectory", {}).get("n_tasks")
        rows = []
        for name, r in pm["models"].items():
            g = r.get("per_phase", {}).get("crossing")
            if not g:
                continue
            ph = g["per_horizon"]
            rows.append(
                [
                    name,
                    *(num(_at(ph, h, "lateral_rmse"), 2) for h in HORIZONS),
                    f"{num(_at(ph, '3', 'lateral_mean_error'), 2)} / "
                    f"{num(_at(ph, '4', 'lateral_mean_error'), 2)}",
                    num(g["trajectory"]["nll_per_point"]),
                    num(_at(ph, "3", "coverage_90"), 2),
                ]
            )
        lines += [
            f"**Protocol `{protocol}`** ({n} forecasts)",
            "",
            *markdown_table(header, rows),
            "",
        ]
        for key, what in (
            ("paired_bootstrap", "on these forecasts"),
            ("paired_bootstrap_all", "on all forecasts (every phase and lane keeping)"),
        ):
            if pm.get(key):
                lines += _paired_lines(
                    pm[key],
                    f"ARNP minus the best other model at each horizon, {what} (lateral RMSE, m; "
                    "paired bootstrap over test scenarios, 95 % interval):",
                )
    return lines


def _phase_table(pm: dict) -> list[str]:
    groups = [
        g
        for g in ("all", *GROUP_TITLES)
        if g == "all" or any(g in r.get("per_phase", {}) for r in pm["models"].values())
    ]
    rows = []
    for name, r in pm["models"].items():
        cells = [name]
        for g in groups:
            b = r if g == "all" else r.get("per_phase", {}).get(g)
            cells.append(
                f"{num(_at(b['per_horizon'], '3', 'lateral_rmse'), 2)} / "
                f"{num(b['trajectory']['nll_per_point'], 2)}"
                if b
                else "—"
            )
        rows.append(cells)
    first = next(iter(pm["models"].values()))
    counts = {
        g: first.get("per_phase", {}).get(g, {}).get("trajectory", {}).get("n_tasks")
        for g in groups
        if g != "all"
    }
    return [
        "### By manoeuvre phase: lateral RMSE 3 s (m) / NLL (nats per point)",
        "",
        *markdown_table(["model", *(GROUP_TITLES.get(g, g) for g in groups)], rows),
        "",
        "Forecasts per group: " + json.dumps(counts),
        "",
    ]


def _neighbour_table(metrics: dict) -> list[str]:
    """Each model with the neighbours (``causal``) and on the ego alone (``causal-ego``)."""
    pr = metrics["protocols"]
    if not all(p in pr and pr[p].get("models") for p in ("causal", "causal-ego")):
        return []
    paired = metrics.get("neighbours_paired", {})

    def cell(r, group):
        b = r if group == "all" else r.get("per_phase", {}).get(group)
        if not b:
            return "—"
        ph = b["per_horizon"]
        return (
            f"{num(_at(ph, '3', 'lateral_rmse'), 2)} / {num(_at(ph, '4', 'lateral_rmse'), 2)}, "
            f"{num(b['trajectory']['nll_per_point'], 2)}"
        )

    rows = []
    for name, r in pr["causal"]["models"].items():
        e = pr["causal-ego"]["models"].get(name)
        if e is None:
            continue
        p = paired.get(name, {}).get("all", {})
        rows.append(
            [
                name,
                cell(r, "all"),
                cell(e, "all"),
                diff_ci(p.get("3")),
                diff_ci(p.get("4")),
                cell(r, "crossing"),
                cell(e, "crossing"),
            ]
        )
    header = (
        "model",
        "all: with",
        "all: ego only",
        "with - ego only 3 s [95 %]",
        "4 s [95 %]",
        "crossing: with",
        "crossing: ego only",
    )
    return [
        "## How much the neighbours help",
        "",
        "Each model trained and tested with the side grid of surrounding vehicles (`causal`) and "
        "with every other vehicle removed (`causal-ego`, the same scenarios and forecasts). "
        "Lateral RMSE (m) at 3 s / 4 s and NLL (nats per point); all forecasts, and those whose "
        "horizon contains a crossing.",
        "",
        *markdown_table(header, rows),
        "",
        "The differences are lateral RMSE with minus without the neighbours on all forecasts, "
        "with the 95 % interval of a paired bootstrap over test scenarios (negative: the "
        "neighbours help).",
        "",
    ]


def _table_one(pm: dict) -> list[str]:
    rows = []
    for name, r in pm["models"].items():
        ph = r["per_horizon"]
        rows.append(
            [
                name,
                "mu",
                *(num(_at(ph, h, "lateral_mean_error")) for h in HORIZONS),
                num(r["trajectory"]["nll_per_point"]),
            ]
        )
        rows.append(["", "sigma", *(num(_at(ph, h, "lateral_error_std")) for h in HORIZONS), ""])
    return [
        "### Table I layout: lateral error of the predictive mean (m), NLL",
        "",
        "mu: signed mean error (prediction - truth), sigma: its standard deviation; "
        "NLL: nats per target point, both axes jointly, over all horizons (metres).",
        "",
        *markdown_table(("model", "", "1s", "2s", "3s", "4s", "NLL"), rows),
    ]


def _accuracy_table(pm: dict) -> list[str]:
    rows = []
    for name, r in pm["models"].items():
        ph, t = r["per_horizon"], r["trajectory"]
        rows.append(
            [
                name,
                " / ".join(num(_at(ph, h, "lateral_rmse"), 2) for h in HORIZONS),
                num(_at(ph, "4", "longitudinal_rmse"), 2),
                num(_at(ph, "3", "nll")),
                num(_at(ph, "3", "crps_lateral")),
                num(_at(ph, "3", "coverage_50"), 2),
                num(_at(ph, "3", "coverage_90"), 2),
                num(t["ade"], 2),
                num(t["fde"], 2),
            ]
        )
    header = (
        "model",
        "lat RMSE 1/2/3/4 s (m)",
        "lon RMSE 4 s (m)",
        "NLL 3 s",
        "CRPS lat 3 s",
        "cov50 lat 3 s",
        "cov90 lat 3 s",
        "ADE",
        "FDE",
    )
    return ["", "### Accuracy and calibration", "", *markdown_table(header, rows)]


def _recalibration_table(pm: dict) -> list[str]:
    rows = []
    for name, r in pm["models"].items():
        if not _has_recalibration(r):
            continue
        c = r["calibration"]
        b, v = c["before"].get("3", {}), c.get("variance_scaled", {}).get("3", {})
        i, ph = c.get("isotonic", {}).get("3", {}), r["per_horizon"].get("3", {})
        cf = c.get("conformal_90", {}).get("3", {})
        rows.append(
            [
                name,
                num(b.get("coverage_90_lateral"), 2),
                num(b.get("qce_lateral")),
                num(v.get("coverage_90_lateral"), 2),
                num(v.get("qce_lateral")),
                num(ph.get("nll_lateral")),
                num(v.get("nll_lateral")),
                num(i.get("coverage_90_lateral"), 2),
                num(i.get("qce_lateral")),
                num(cf.get("coverage_90_lateral"), 2),
                num(cf.get("nll_lateral")),
            ]
        )
    if not rows:
        return []
    header = (
        "model",
        "cov90 before",
        "QCE before",
        "cov90 var-scaled",
        "QCE var-scaled",
        "NLL lat before",
        "NLL lat var-scaled",
        "cov90 isotonic",
        "QCE isotonic",
        "cov90 conformal",
        "NLL lat conformal",
    )
    return [
        "",
        "### Recalibration (fitted on validation, measured on test), lateral, 3 s",
        "",
        *markdown_table(header, rows),
    ]


def _groups_cell(groups: dict, min_n: int = 100) -> str:
    """The range of the groups' coverage over those with at least ``min_n`` forecasts."""
    big = [g["coverage"] for g in groups.values() if g["n_forecasts"] >= min_n]
    if not big:
        return ""
    inside = sum(0.85 <= c <= 0.95 for c in big)
    return f"{min(big):.2f}-{max(big):.2f} ({inside} of {len(big)} in 0.85-0.95)"


def _conditional_table(pm: dict) -> list[str]:
    """90 % coverage at 3 s on the crossings and on the keeps apart, and in the groups known
    at t0, as the model gives it and under the marginal and the Mondrian recalibrations."""
    rows = []
    for name, r in pm["models"].items():
        c = r.get("calibration", {}).get("conditional_3s")
        if not c:
            continue
        for how, man in c["manoeuvre"].items():
            cr, kp = man.get("crossing"), man.get("keep")
            rows.append([
                name, how, coverage_ci(cr), coverage_ci(cr, 50), num((cr or {}).get("nll_lateral")),
                f"{cr['n_forecasts']} / {cr['n_scenarios']}" if cr else "",
                coverage_ci(kp), num((kp or {}).get("width_90"), 2),
                f"{kp['n_forecasts']} / {kp['n_scenarios']}" if kp else "",
                _groups_cell(c["groups"].get(how, {})),
            ])  # fmt: skip
    if not rows:
        return []
    header = ("model", "calibration", "crossing cov90", "crossing cov50", "crossing NLL lat",
              "crossing forecasts / scenarios", "keep cov90", "keep 90 % width (m)",
              "keep forecasts / scenarios", "groups known at t0 (>= 100 forecasts)")  # fmt: skip
    return [
        "",
        "### Coverage on the manoeuvre, on lane keeping and in groups known at t0, lateral, 3 s",
        "",
        "Intervals: 95 % over test scenarios. `conformal`: one split-conformal factor per target "
        "time; `mondrian`: one per group of the ego's lateral speed and the predicted "
        "probability of a change at t0 (bins at validation quantiles), fitted on validation.",
        "",
        *markdown_table(header, rows),
    ]


def _intent_ece_table(pm: dict) -> list[str]:
    """Each model's expected calibration error of its lane-change probabilities 3 s ahead."""
    rows = []
    for name, r in pm["models"].items():
        it = r.get("intent_3s")
        if not it:
            continue
        e, fr = it["ece"], it["frequency"]
        rows.append([name, num(it["ece_mean"], 3), *(num(e[k], 3) for k in ("left", "keep",
                     "right")), " / ".join(f"{fr[k]:.2f}" for k in ("left", "keep", "right")),
                     it["n"]])  # fmt: skip
    if not rows:
        return []
    header = ("model", "ECE mean", "ECE left", "ECE keep", "ECE right",
              "frequency left / keep / right", "forecasts")  # fmt: skip
    return [
        "",
        "### Lane-change probabilities 3 s ahead: expected calibration error",
        "",
        "The predictive mass past each marking 3 s after t0 (the markings' distances known at "
        "t0) against the manoeuvre within those 3 s; 10 bins a class.",
        "",
        *markdown_table(header, rows),
    ]


def _training_table(pm: dict) -> list[str]:
    rows = [
        [name, t.get("seconds"), t.get("steps"), t.get("steps_per_second"), t.get("reused")]
        for name, r in pm["models"].items()
        if _has_training(r)
        for t in [r["training"]]
    ]
    if not rows:
        return []
    return [
        "",
        "### Training",
        "",
        *markdown_table(("model", "seconds", "steps", "steps/s", "reused"), rows),
    ]


def _protocol_section(protocol: str, pm: dict, figures: list) -> list[str]:
    lines = [f"## Protocol `{protocol}`", ""]
    if "skipped" in pm:
        return lines + [f"Skipped: {pm['skipped']}", ""]
    lines += _phase_table(pm)
    fig = f"{protocol}_intent.png"
    lines += intent_lines(pm.get("intent") or {}, figure=fig if fig in figures else None,
                          level="###")  # fmt: skip
    lines += _table_one(pm)
    lines += _accuracy_table(pm)
    lines += _recalibration_table(pm)
    lines += _conditional_table(pm)
    lines += _intent_ece_table(pm)
    lines += _training_table(pm)
    return lines + [""]


def _curve_sections(metrics: dict) -> list[str]:
    lines = []
    for key, title, xl in (
        ("data_efficiency", "Data efficiency", "training scenarios"),
        ("few_shot", "Few-shot adaptation", "context points"),
    ):
        block = metrics.get(key)
        if not block:
            continue
        rows = [
            [m, k, num(r["lateral_rmse_3s"]), num(r["nll_per_point"])]
            for m, v in block["models"].items()
            for k, r in v.items()
        ]
        lines += [
            f"## {title} (protocol `{block['protocol']}`)",
            "",
            *markdown_table(("model", xl, "lateral RMSE 3 s", "NLL per point"), rows),
            "",
        ]
    return lines


def _sim2real_intro(s2r: dict) -> str:
    def setting(key, what):
        return f", {what} `{json.dumps(s2r[key])}`" if s2r.get(key) else ""

    seen = (
        "(with their neighbours, like the real data)"
        if s2r.get("simulated_neighbours")
        else "(ego-only, like the real files)"
    )
    return (
        f"Trained on {s2r['n_sim_scenarios']} simulated scenarios of the simulator's "
        f"`{s2r.get('regime', 'i80')}` regime {seen}"
        + setting("model_config", "model settings")
        + setting("sim_config", "simulator settings")
        + setting("fit_config", "training settings")
        + f", evaluated on the real test scenarios {s2r['real_scenarios']}."
    )


def _sim2real_section(s2r: dict | None) -> list[str]:
    if not s2r:
        return []
    first = next(iter(s2r["curves"]))
    rows = [
        [
            n,
            variant,
            " / ".join(num(r["lateral_rmse"].get(h), 2) for h in HORIZONS),
            # three decimals: 0.796 is not 0.80
            f"{num(r['coverage_90_3s'])}"
            + (f" {interval(r['coverage_90_3s_ci95'])}" if r.get("coverage_90_3s_ci95") else ""),
            num(r["nll_per_point"]),
        ]
        for n, row in s2r["curves"].items()
        for variant, r in row.items()
        if not (variant == "sim" and n != first)
    ]
    header = (
        "real training scenarios",
        "variant",
        "lateral RMSE 1/2/3/4 s (m)",
        "cov90 3 s [95 % interval over test scenarios]",
        "NLL per point",
    )
    return [
        f"## Sim-to-real ({s2r['model']}, protocol `{s2r['protocol']}`)",
        "",
        _sim2real_intro(s2r),
        "",
        *markdown_table(header, rows),
        "",
    ]


def _figure_section(metrics: dict) -> list[str]:
    figs = [f for v in metrics.get("figures", {}).values() for f in v]
    if not figs:
        return []
    return ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]


def write_report(metrics: dict, path, title: str = "reproduction report") -> None:
    """``path`` (markdown) from a ``metrics.json`` dict of ``reproduce`` or ``evaluate``."""
    lines = _preamble(metrics, title)
    lines += _main_tables(metrics)
    lines += _neighbour_table(metrics)
    for protocol, pm in metrics["protocols"].items():
        lines += _protocol_section(protocol, pm, metrics.get("figures", {}).get(protocol, []))
    lines += _curve_sections(metrics)
    lines += _sim2real_section(metrics.get("sim_to_real"))
    lines += _figure_section(metrics)
    atomic_write_bytes(path, "\n".join(lines).encode())
