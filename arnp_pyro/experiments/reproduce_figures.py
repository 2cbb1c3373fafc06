"""The figures of ``arnp reproduce``: per protocol (error, coverage, reliability, PIT, phase,
fan charts), the data-efficiency and few-shot curves, and the sim-to-real curves."""

from __future__ import annotations

from pathlib import Path

import torch

from arnp_pyro.inference.diagnostics import plot_pit_ecdf, to_datatree
from arnp_pyro.inference.evaluate import RELIABILITY_LEVELS
from arnp_pyro.inference.predict import mixture_draws

__all__ = [
    "PIT_SETTING",
    "by_horizon",
    "pit_figure_jobs",
    "draw_pit_figure",
    "protocol_figures",
    "curve_figures",
    "sim_to_real_figures",
]

#: (draws from each forecast's predictive mixture, forecasts per panel, ArviZ envelope
#: simulations) of the PIT Δ-ECDF figures; the quick run's smaller setting draws each figure
#: about 5x faster (ArviZ's own data checks and its envelope simulation cost grow with the
#: draws x forecasts and with the simulations)
PIT_SETTING = {"full": (1000, 600, 1000), "quick": (100, 200, 100)}


def by_horizon(block: dict) -> dict:
    """A metrics block keyed by horizon (JSON strings) with float keys, as the figures use."""
    return {float(h): v for h, v in block.items()}


def _reliability(block: dict) -> dict:
    """horizon -> observed lateral coverage at each of ``RELIABILITY_LEVELS``."""
    return {h: v["reliability_lateral"] for h, v in block.items() if "reliability_lateral" in v}


def pit_figure_jobs(protocol: str, forecasts: dict, figdir: Path, pit=PIT_SETTING["full"]):
    """The arguments of :func:`draw_pit_figure` for each model's PIT Δ-ECDF figure (drawn in
    worker processes by ``reproduce``: ArviZ's envelope and matplotlib's layout are most of
    the figures' time)."""
    n_draws, n_forecasts, n_simulations = pit
    jobs = []
    for m, f in forecasts.items():
        # at most n_forecasts per panel: the envelope's simulation grows with their number
        g = torch.Generator().manual_seed(0)
        keep = torch.randperm(f.y.shape[0], generator=g)[:n_forecasts]
        # draws from the stored mixture components, not the S samples: with S draws the PIT
        # takes S + 1 values and a calibrated model's Δ-ECDF is a sawtooth out of the envelope
        draws = mixture_draws(f.loc[:, keep], f.scale[:, keep], n_draws, seed=0)
        dt = to_datatree(
            draws, f.y[keep], f.mask[keep], f.lead[keep], horizons=(1.0, 2.0, 3.0, 4.0)
        )
        title = f"{m} ({protocol}): PIT Δ-ECDF with 99% envelope"
        jobs.append((dt, figdir / f"{protocol}_pit_ecdf_{m}.png", title, n_simulations))
    return jobs


def draw_pit_figure(dt, path: Path, title: str, n_simulations: int) -> str | None:
    """One PIT Δ-ECDF figure; its file name, or None (with a warning) where it failed."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        plot_pit_ecdf(dt, path, title=title, n_simulations=n_simulations)
        return Path(path).name
    except Exception as e:  # a plot must not lose the numbers
        print(f"warning: PIT plot {Path(path).name} failed: {e}")
        return None


def protocol_figures(
    protocol: str,
    results: dict,
    forecasts: dict,
    figdir: Path,
    tasks,
    pit=PIT_SETTING["full"],
    pit_names: list | None = None,
) -> list[str]:
    """The figures of one protocol; ``pit_names``: its PIT figures already drawn
    (:func:`pit_figure_jobs`), or None to draw them here."""
    from arnp_pyro.inference.figures import plot_error_by_phase_of, plot_fan_charts_of
    from arnp_pyro.plotting import (
        plot_error_vs_horizon,
        plot_fan_chart,
        plot_intent_reliability,
        plot_reliability,
        plot_reliability_diagram,
        plot_sharpness_calibration,
    )

    figdir.mkdir(parents=True, exist_ok=True)
    made = []
    per_h = {m: {float(h): v for h, v in r["per_horizon"].items()} for m, r in results.items()}
    p = figdir / f"{protocol}_error_vs_horizon.png"
    plot_error_vs_horizon(per_h, p)
    made.append(p.name)
    cov, pts = {}, {}
    for m, r in results.items():
        hs = [h for h in (1.0, 2.0, 3.0, 4.0) if h in r["per_horizon"]]
        cov[m] = {
            lvl: sum(r["per_horizon"][h][f"coverage_{int(lvl * 100)}_lateral"] for h in hs)
            / max(len(hs), 1)
            for lvl in (0.5, 0.8, 0.9, 0.95)
        }
        if 3.0 in r["per_horizon"]:
            pts[m] = (
                r["per_horizon"][3.0]["qce_lateral"],
                r["per_horizon"][3.0]["sharpness_90_lateral"],
            )
    p = figdir / f"{protocol}_coverage_vs_nominal.png"
    plot_reliability(cov, p)
    made.append(p.name)
    curves = {
        m: {
            "raw": _reliability(r["calibration"]["before"]),
            "isotonic": _reliability(r["calibration"].get("isotonic", {})),
        }
        for m, r in results.items()
    }
    p = figdir / f"{protocol}_reliability_diagram.png"
    plot_reliability_diagram(
        curves,
        RELIABILITY_LEVELS,
        p,
        title=f"reliability, protocol {protocol} (all test forecasts)",
    )
    made.append(p.name)
    intent = {m: r["intent_3s"] for m, r in results.items() if r.get("intent_3s")}
    if intent:
        p = figdir / f"{protocol}_intent_reliability.png"
        plot_intent_reliability(intent, p, title=f"lane-change probabilities 3 s ahead, "
                                f"protocol {protocol} (test forecasts)")  # fmt: skip
        made.append(p.name)
    if pts:
        p = figdir / f"{protocol}_sharpness_vs_calibration.png"
        plot_sharpness_calibration(pts, p)
        made.append(p.name)
    if pit_names is None:  # drawn here, one after the other
        pit_names = [draw_pit_figure(*j) for j in pit_figure_jobs(protocol, forecasts, figdir, pit)]
    made += [n for n in pit_names if n]
    p = figdir / f"{protocol}_error_by_phase.png"
    if plot_error_by_phase_of(
        results, p, title=f"error against horizon by manoeuvre phase, protocol {protocol}"
    ):
        made.append(p.name)
    p = figdir / f"{protocol}_fan_charts_time.png"
    if plot_fan_charts_of(
        forecasts, tasks, p, title=f"lateral forecasts against time, protocol {protocol}"
    ):
        made.append(p.name)
    if "arnp" in forecasts:
        f = forecasts["arnp"]
        # the forecast nearest the crossing, from the first test scenario
        b = tasks.batch(tasks.eval_pairs)
        i = int(torch.argmin(b.t0.abs() + 100 * (~f.mask.all(1)).float()))
        hist = b.yc[i][b.mask_c[i]]
        mean, std = (
            f.loc[:, i].mean(0),
            ((f.scale[:, i] ** 2 + f.loc[:, i] ** 2).mean(0) - f.loc[:, i].mean(0) ** 2)
            .clamp_min(0)
            .sqrt(),
        )
        p = figdir / f"{protocol}_fan_chart_arnp.png"
        plot_fan_chart(
            hist,
            f.y[i],
            mean,
            std,
            p,
            title=f"ARNP ({protocol}), {b.scenario[i]}, t0 = {float(b.t0[i]):.1f} s",
        )
        made.append(p.name)
    return made


def curve_figures(de: dict, fs: dict, figdir: Path) -> list[str]:
    from arnp_pyro.plotting import plot_curve

    figdir.mkdir(parents=True, exist_ok=True)
    names = []
    for key, block, xl in (
        ("data_efficiency", de, "training scenarios"),
        ("few_shot", fs, "context points"),
    ):
        for metric, yl in (
            ("lateral_rmse_3s", "lateral RMSE at 3 s (m)"),
            ("nll_per_point", "NLL (nats per point)"),
        ):
            curves = {
                m: ([int(k) for k in v], [v[k][metric] for k in v])
                for m, v in block["models"].items()
                if v
            }
            if curves:
                p = figdir / f"{key}_{metric}.png"
                plot_curve(curves, p, xl, yl, logx=key == "data_efficiency")
                names.append(p.name)
    return names


def sim_to_real_figures(s2r: dict, figdir: Path) -> list[str]:
    """Lateral RMSE at 3 s and NLL of each sim-to-real variant against the real training
    scenarios."""
    from arnp_pyro.plotting import plot_curve

    figdir.mkdir(parents=True, exist_ok=True)
    names = []
    for metric, yl in (("rmse3", "lateral RMSE at 3 s (m)"), ("nll", "NLL (nats per point)")):
        curves = {}
        for variant in ("sim", "sim+finetune", "real-only", "cv"):
            xs, ys = [], []
            for n, row in s2r["curves"].items():
                if variant in row:
                    r = row[variant]
                    xs.append(max(int(n), 1))
                    ys.append(
                        r["lateral_rmse"].get("3") if metric == "rmse3" else r["nll_per_point"]
                    )
            if xs:
                curves[variant] = (xs, ys)
        p = figdir / f"sim_to_real_{metric}.png"
        plot_curve(curves, p, "real training scenarios (0 plotted at 1)", yl, logx=True)
        names.append(p.name)
    return names
