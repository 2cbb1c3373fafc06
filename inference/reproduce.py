"""``arnp reproduce``: simulate (or read) data, train every registered model, evaluate all on the
same held-out scenarios, and write ``report.md``, ``metrics.json`` and figures.

``metrics.json`` schema (version 2; version 1's keys are kept, ``per_phase`` is new):

* ``schema_version``, ``created``, ``config`` (the run's settings), ``versions``, ``data``
  (source, scenario counts per split, split seed);
* ``protocols.<paper|causal>.models.<name>``:
  ``per_horizon.<h>`` (h = "1".."5", seconds) with at least ``lateral_mean_error``,
  ``lateral_error_std``, ``lateral_mae``, ``lateral_rmse``, ``nll`` (nats per point, joint over
  both axes, metres), ``crps_lateral``, ``coverage_50``, ``coverage_90`` (lateral central
  intervals) and ``n`` (forecasts); ``trajectory`` (``ade``, ``fde``, ``nll_per_point``,
  ``energy_score_trajectory``); ``calibration`` (``before``, ``variance_scaled``, ``isotonic``);
  ``training`` (``seconds``, ``steps``, ``steps_per_second``, ``reused``);
  ``per_phase.<group>`` (``crossing``: t0 in [-horizon, 0) of a change, the paper's manoeuvre;
  ``before``, ``after``, ``keep``, ``crossing_left``, ``crossing_right``) with ``per_horizon``
  and ``trajectory`` as above;
* ``protocols.<p>.skipped``: reason, where a protocol could not run;
* ``data_efficiency``: per model, per number of training scenarios, lateral RMSE at 3 s and NLL;
* ``few_shot``: per model, per number of context points, lateral RMSE at 3 s and NLL.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from arnp_pyro import __version__
from arnp_pyro.data import ScenarioSet, SchemaError, TaskConfig, TaskSet, load_any, simulate
from arnp_pyro.data.schema import atomic_write_bytes

from .checkpoint import completed_run, load_run, matches_run
from .compare import paired_bootstrap
from .diagnostics import arviz_versions, plot_pit_ecdf, to_datatree
from .evaluate import RELIABILITY_LEVELS, collect, evaluate
from .intent import intent_lines, intent_summary, plot_intent_of
from .metrics import horizon_index
from .predict import mixture_draws
from .study import fit_fields
from .svi import FitConfig, fit, torch_threads

__all__ = [
    "ReproduceConfig",
    "reproduce",
    "main_experiment",
    "comparison_figures",
    "data_efficiency_experiment",
    "few_shot_experiment",
    "sim2real_experiment",
    "write_report",
    "evaluate_runs",
]

#: (draws from each forecast's predictive mixture, forecasts per panel, ArviZ envelope
#: simulations) of the PIT Δ-ECDF figures; the quick run's smaller setting draws each figure
#: about 5x faster (ArviZ's own data checks and its envelope simulation cost grow with the
#: draws x forecasts and with the simulations)
PIT_SETTING = {"full": (1000, 600, 1000), "quick": (200, 300, 200)}


def _all_models():
    from arnp_pyro.models import REGISTRY

    order = ["arnp", "anp", "np", "rmin", "lstm", "rkhs", "cv", "ca"]
    return tuple([m for m in order if m in REGISTRY] + sorted(set(REGISTRY) - set(order)))


@dataclass
class ReproduceConfig:
    quick: bool = False
    seed: int = 0
    data: str | None = None
    n_scenarios: int | None = None  # default 1000 (quick: 160)
    models: tuple = field(default_factory=_all_models)
    protocols: tuple = ("causal", "paper")
    steps: int | None = None  # default 3000 (quick: 200)
    batch_size: int = 16
    lr: float = 1e-3
    num_samples: int | None = None  # default 32 (quick: 16)
    eval_t0_step_s: float | None = None  # default 0.5 (quick: 1.0)
    data_efficiency: tuple | None = None  # default (25, 50, 100, 200, 400, 700); quick (25, 100)
    data_efficiency_models: tuple = ("arnp", "rmin", "cv")
    data_efficiency_steps: int | None = None  # default 1500 (quick 150)
    few_shot_points: tuple = (0, 1, 2, 5, 10, 20, 31)
    few_shot_models: tuple = ("arnp", "anp", "rmin", "cv")
    reuse: bool = True
    threads: int | None = None
    device: str = "cpu"  # where models train and predict (the data is built on the CPU)
    sim2real: bool = False  # train on simulated (ego-only) data, test on the given real data
    sim2real_model: str = "arnp"
    sim2real_n_sim: int | None = None  # default 600 (quick 150)
    sim2real_finetune_steps: int | None = None  # default 500 (quick 100)
    sim2real_regime: str | None = None  # simulator regime; default: the data's site (us101/i80)
    # SVI steps of the simulator's model and of the real-only ones (one budget); default: steps
    sim2real_steps: int | None = None
    sim2real_model_config: dict | None = None  # the model's settings (constructor keywords)
    sim2real_sim_config: dict | None = None  # SimConfig overrides of the simulated set
    sim2real_fit_config: dict | None = None  # FitConfig overrides of its training from scratch
    # the task: seconds of history (context) and of horizon (targets); history default 3 s, or
    # 2 s on data whose scenarios are short (median ego track under 10 s, e.g. CommonRoad)
    history_s: float | None = None
    horizon_s: float = 4.0
    tuned: str | None = None  # tuned.json of `arnp study`: each model's chosen settings

    def resolved(self) -> ReproduceConfig:
        q = self.quick
        d = dict(asdict(self))
        d["n_scenarios"] = self.n_scenarios or (160 if q else 1000)
        d["steps"] = self.steps or (200 if q else 3000)
        d["num_samples"] = self.num_samples or (16 if q else 32)
        d["eval_t0_step_s"] = self.eval_t0_step_s or (1.0 if q else 0.5)
        d["data_efficiency"] = self.data_efficiency or (
            (25, 100) if q else (25, 50, 100, 200, 400, 700)
        )
        d["data_efficiency_steps"] = self.data_efficiency_steps or (150 if q else 1500)
        d["sim2real_n_sim"] = self.sim2real_n_sim or (150 if q else 600)
        d["sim2real_finetune_steps"] = self.sim2real_finetune_steps or (100 if q else 500)
        if q and self.few_shot_points == ReproduceConfig.few_shot_points:
            d["few_shot_points"] = (0, 2, 10, 31)
        if q and self.data_efficiency_models == ReproduceConfig.data_efficiency_models:
            d["data_efficiency_models"] = ("arnp", "cv")
        return ReproduceConfig(**d)


def _load_data(cfg: ReproduceConfig, out: Path) -> ScenarioSet:
    if cfg.data:
        sset = load_any(cfg.data)
    else:
        cache = out / "data" / f"sim-i80-v2-n{cfg.n_scenarios}-s{cfg.seed}"
        if cache.exists():
            sset = ScenarioSet.load(cache)  # evaluation sets are generated once and cached
        else:
            sset = simulate(n_scenarios=cfg.n_scenarios, seed=cfg.seed, progress=True)
            sset.save(cache)
    if not set(sset.scenarios["split"]) >= {"train", "val", "test"}:
        sset = sset.with_split(seed=cfg.seed)
    return sset


#: protocols ``reproduce`` runs: the two of the task builder, and ``causal-ego``, the causal
#: protocol with every other vehicle removed (how much the neighbours help)
PROTOCOLS = ("causal", "paper", "causal-ego")


def _with_task_seconds(cfg: ReproduceConfig, sset: ScenarioSet) -> ReproduceConfig:
    """``cfg`` with ``history_s`` chosen for the data when it was left open."""
    if cfg.history_s is not None:
        return cfg
    ego = sset.tracks[sset.tracks["is_ego"]]
    span = ego.groupby("scenario_id")["t"].agg(lambda t: t.max() - t.min())
    return replace(cfg, history_s=2.0 if float(span.median()) < 10.0 else 3.0)


def _task_sets(
    sset: ScenarioSet,
    cfg: ReproduceConfig,
    protocol: str,
    splits=("train", "val", "test"),
    task_over: dict | None = None,
):
    """TaskSets of ``splits`` under ``protocol`` (``causal-ego``: causal on the ego alone);
    ``cfg`` gives ``history_s``, ``horizon_s`` and ``eval_t0_step_s``, ``task_over`` other
    TaskConfig fields (a study's window-length ablation)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    data = sset.ego_only() if protocol == "causal-ego" else sset
    tc = TaskConfig(
        protocol="paper" if protocol == "paper" else "causal",
        history_s=cfg.history_s,
        horizon_s=cfg.horizon_s,
        eval_t0_step_s=cfg.eval_t0_step_s,
        **(task_over or {}),
    )
    return [TaskSet(data.split(s), tc) for s in splits]


def _read_tuned(path) -> dict:
    """Per model ``{"model": overrides, "fit": settings}`` from a study's ``tuned.json``."""
    if not path:
        return {}
    p = Path(path)
    if not p.exists():
        raise SchemaError(f"{p}: no such file (the tuned.json written by `arnp study`)")
    try:
        doc = json.loads(p.read_text())
        models = doc["models"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise SchemaError(f"{p}: not a tuned.json of `arnp study` ({e})") from None
    return {m: {"model": v.get("model", {}), "fit": v.get("fit", {})} for m, v in models.items()}


def _site_regime(sset: ScenarioSet) -> str:
    sites = set(sset.scenarios["site"].astype(str))
    return "us101" if any("101" in x for x in sites) else "i80"


def _fit_config(cfg: ReproduceConfig, steps: int) -> FitConfig:
    every = max(10, min(250, steps // 6))
    return FitConfig(
        steps=steps,
        batch_size=cfg.batch_size,
        lr=cfg.lr,
        val_every=every,
        log_every=max(1, every // 2) if every % 2 == 0 else every,
        checkpoint_every=every,
        val_tasks=128,
        val_samples=8,
        seed=cfg.seed,
    )


def _train_or_reuse(
    name,
    run_dir: Path,
    train,
    val,
    fcfg: FitConfig,
    cfg: ReproduceConfig,
    progress: bool,
    model_overrides: dict | None = None,
):
    from arnp_pyro.models import build

    model = build(name, model_overrides or {}, seed=cfg.seed).to(cfg.device)
    same = cfg.reuse and matches_run(run_dir, fcfg, train.config, model)
    if same and completed_run(run_dir, fcfg, train.config, model):
        model, _, _ = load_run(run_dir, device=cfg.device)
        return model, {
            "reused": True,
            "seconds": None,
            "steps": fcfg.steps,
            "steps_per_second": None,
        }
    # a run of the same settings cut off by a kill continues from its last checkpoint
    resume = same and model.trainable and (run_dir / "checkpoint.pt").exists()
    t = time.time()
    r = fit(
        model,
        train,
        val,
        fcfg,
        run_dir=run_dir,
        resume=resume,
        progress=progress,
        run_info={"seed": cfg.seed, "n_train": len(train), "n_val": len(val)},
    )
    model, _, _ = load_run(run_dir, device=cfg.device)  # the best validation checkpoint
    return model, {
        "reused": False,
        "seconds": round(time.time() - t, 1),
        "steps": r.step,
        "steps_per_second": round(r.steps_per_second, 2) if model.trainable else None,
        "best_val_nll": r.best_val_nll,
    }


def _strip(res: dict) -> dict:
    return {k: v for k, v in res.items() if not k.startswith("_")}


def _jsonable(o):
    if isinstance(o, dict):
        return {
            str(k if not isinstance(k, float) else f"{k:g}"): _jsonable(v) for k, v in o.items()
        }
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and o != o:
        return None
    return o


def _by_horizon(block: dict) -> dict:
    """A metrics block keyed by horizon (JSON strings) with float keys, as the figures use."""
    return {float(h): v for h, v in block.items()}


def _reliability(block: dict) -> dict:
    """horizon -> observed lateral coverage at each of ``RELIABILITY_LEVELS``."""
    return {h: v["reliability_lateral"] for h, v in block.items() if "reliability_lateral" in v}


def _paired_against_best(
    models: dict, forecasts: dict, seed: int, focus: str = "arnp", group: str = "crossing"
) -> dict:
    """Per horizon, ARNP's lateral RMSE minus that of the best other model there, with the 95 %
    interval of a paired bootstrap over test scenarios; on the forecasts of one phase
    (``crossing``: the manoeuvre) or on ``all`` of them."""
    if focus not in forecasts or len(forecasts) < 2:
        return {}

    def block(r):
        return r if group == "all" else r.get("per_phase", {}).get(group)

    out = {}
    f = forecasts[focus]
    idx = [i for i, ph in enumerate(f.phase or []) if group == "all" or ph == group]
    if not idx:
        return {}
    for h in ("1", "2", "3", "4"):
        rmse = {
            n: block(r)["per_horizon"].get(h, {}).get("lateral_rmse")
            for n, r in models.items()
            if n != focus and n in forecasts and block(r)
        }
        rmse = {n: v for n, v in rmse.items() if v is not None}
        if not rmse:
            continue
        best = min(rmse, key=rmse.get)
        r = paired_bootstrap(f.select(idx), forecasts[best].select(idx), float(h), seed=seed)
        if r is not None:
            out[h] = {"against": best, **r}
    return out


def _neighbour_bootstrap(trained: dict, models, seed: int) -> dict:
    """Per model and horizon (3 s, 4 s), lateral RMSE with the neighbours (``causal``) minus
    without them (``causal-ego``), paired over test scenarios, on all forecasts and on the
    crossing ones."""
    out = {}
    for name in models:
        if ("causal", name) not in trained or ("causal-ego", name) not in trained:
            continue
        fw, fe = trained[("causal", name)][1], trained[("causal-ego", name)][1]
        res = {}
        for group in ("all", "crossing"):
            idx = [i for i, ph in enumerate(fw.phase or []) if group == "all" or ph == group]
            if not idx:
                continue
            for h in ("3", "4"):
                r = paired_bootstrap(fw.select(idx), fe.select(idx), float(h), seed=seed)
                if r is not None:
                    res.setdefault(group, {})[h] = r
        out[name] = res
    return out


def _figures(
    protocol: str, results: dict, forecasts: dict, figdir: Path, tasks, pit=PIT_SETTING["full"]
) -> list[str]:
    from arnp_pyro.plotting import (
        plot_error_vs_horizon,
        plot_fan_chart,
        plot_reliability,
        plot_reliability_diagram,
        plot_sharpness_calibration,
    )

    from .figures import plot_error_by_phase_of, plot_fan_charts_of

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
    if pts:
        p = figdir / f"{protocol}_sharpness_vs_calibration.png"
        plot_sharpness_calibration(pts, p)
        made.append(p.name)
    n_draws, n_forecasts, n_simulations = pit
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
        p = figdir / f"{protocol}_pit_ecdf_{m}.png"
        try:
            plot_pit_ecdf(
                dt,
                p,
                title=f"{m} ({protocol}): PIT Δ-ECDF with 99% envelope",
                n_simulations=n_simulations,
            )
            made.append(p.name)
        except Exception as e:  # a plot must not lose the numbers
            print(f"warning: PIT plot for {m} failed: {e}")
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


def _curve_metrics(model, tasks, cfg, context_points=None) -> dict:
    from .metrics import horizon_metrics

    f = collect(model, tasks, cfg.num_samples, cfg.seed, context_points=context_points)
    ph = horizon_metrics(f.loc, f.scale, f.samples, f.y, f.mask, f.lead, (3.0,))
    from .metrics import trajectory_metrics

    tr = trajectory_metrics(f.loc, f.scale, f.samples, f.y, f.mask)
    r3 = ph.get(3.0, {})
    return {
        "lateral_rmse_3s": r3.get("lateral_rmse"),
        "nll_3s": r3.get("nll"),
        "nll_per_point": tr["nll_per_point"],
        "ade": tr["ade"],
    }


def _header(cfg: ReproduceConfig, sset: ScenarioSet) -> dict:
    """The metrics' preamble: settings, versions and data."""
    return {
        "schema_version": 2,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": _jsonable(asdict(cfg)),
        "versions": {
            "arnp-pyro": __version__,
            "torch": torch.__version__,
            "pyro-ppl": __import__("pyro").__version__,
            **arviz_versions(),
            "python": platform.python_version(),
        },
        "data": {
            "source": cfg.data
            or f"simulator (i80 regime, {cfg.n_scenarios} scenarios, seed {cfg.seed})",
            "scenarios": sset.scenarios["split"].value_counts().to_dict(),
            "split_seed": cfg.seed,
            "has_neighbours": sset.has_neighbours,
            "kinds": sset.kind_counts(),
        },
    }


def main_experiment(cfg: ReproduceConfig, sset: ScenarioSet, out: Path, progress: bool):
    """Every model under every protocol, trained (or reused) and evaluated on the test split.

    Returns the ``protocols`` section and ``trained``: ``(protocol, model) -> (model,
    forecasts, test tasks)`` for the experiments that build on it.
    """
    from tqdm.auto import tqdm

    fcfg = _fit_config(cfg, cfg.steps)
    tuned = _read_tuned(cfg.tuned)
    section = {p: {"models": {}} for p in cfg.protocols}
    trained = {}
    jobs = [(p, m) for p in cfg.protocols for m in cfg.models]
    bar = tqdm(jobs, disable=not progress, desc="reproduce", unit="model")
    for protocol, name in bar:
        bar.set_postfix(protocol=protocol, model=name)
        pm = section[protocol]
        if "skipped" in pm:
            continue
        try:
            tr, va, te = _task_sets(sset, cfg, protocol)
        except SchemaError as e:
            pm["skipped"] = str(e)
            continue
        t = tuned.get(name, {})
        model, info = _train_or_reuse(
            name,
            out / "runs" / protocol / name,
            tr,
            va,
            replace(fcfg, **fit_fields(t.get("fit", {}), fcfg.steps)),
            cfg,
            progress=False,
            model_overrides=t.get("model"),
        )
        res = evaluate(model, te, va, cfg.num_samples, cfg.seed)
        trained[(protocol, name)] = (model, res.pop("_forecasts"), te)
        pm["models"][name] = {**_jsonable(_strip(res)), "training": info}
    bar.close()
    return section, trained


def comparison_figures(cfg, section: dict, trained: dict, figdir: Path) -> dict:
    """Per protocol: the figures, and ARNP against the best other model (paired bootstrap on
    the crossing forecasts and on all), added to ``section``. Returns the figure names."""
    figs = {}
    for protocol in cfg.protocols:
        fc = {n: trained[(protocol, n)][1] for n in cfg.models if (protocol, n) in trained}
        if not fc:
            continue
        res = {}
        for n in fc:
            r = section[protocol]["models"][n]
            cal = r["calibration"]
            res[n] = {
                "per_horizon": _by_horizon(r["per_horizon"]),
                "calibration": {k: _by_horizon(cal[k]) for k in ("before", "isotonic") if k in cal},
                "per_phase": {
                    g: {"per_horizon": _by_horizon(v["per_horizon"])}
                    for g, v in r.get("per_phase", {}).items()
                },
            }
        te = next(iter(trained[(protocol, n)][2] for n in fc))
        pit = PIT_SETTING["quick" if cfg.quick else "full"]
        figs[protocol] = _figures(protocol, res, fc, figdir, te, pit)
        if protocol != "paper":  # all three outcomes are open at t0 only without a target lane
            name = f"{protocol}_intent.png"
            title = f"predictive samples 3 s ahead from t0 = -2 s ({protocol})"
            if plot_intent_of(fc, figdir / name, title, seed=cfg.seed):
                section[protocol]["intent"] = {n: intent_summary(f) for n, f in fc.items()}
                figs[protocol].append(name)
        for key, group in (("paired_bootstrap", "crossing"), ("paired_bootstrap_all", "all")):
            paired = _paired_against_best(section[protocol]["models"], fc, cfg.seed, group=group)
            if paired:
                section[protocol][key] = paired
    return figs


def data_efficiency_experiment(cfg, sset, protocol: str, out: Path, progress: bool) -> dict:
    """Lateral RMSE at 3 s and NLL against the number of training scenarios."""
    from tqdm.auto import tqdm

    va, te = _task_sets(sset, cfg, protocol, ("val", "test"))
    train_set = (sset.ego_only() if protocol == "causal-ego" else sset).split("train")
    ids = list(train_set.scenarios["scenario_id"])
    de = {"protocol": protocol, "models": {}}
    sizes = [n for n in cfg.data_efficiency if n <= len(ids)]
    fde = _fit_config(cfg, cfg.data_efficiency_steps)
    for name in [m for m in cfg.data_efficiency_models if m in cfg.models]:
        de["models"][name] = {}
        for n in tqdm(sizes, disable=not progress, desc=f"data efficiency {name}"):
            tr_n = TaskSet(train_set.subset(ids[:n]), te.config)
            model, _ = _train_or_reuse(
                name, out / "runs" / "data_efficiency" / f"{name}-{n}", tr_n, va, fde, cfg, False
            )
            de["models"][name][str(n)] = _curve_metrics(model, te, cfg)
    return de


def few_shot_experiment(cfg, sset, protocol: str, trained: dict) -> dict:
    """The main models of ``protocol`` given only the last k context points."""
    (te,) = _task_sets(sset, cfg, protocol, ("test",))
    fs = {"protocol": protocol, "models": {}}
    for name in [m for m in cfg.few_shot_models if (protocol, m) in trained]:
        model = trained[(protocol, name)][0]
        fs["models"][name] = {
            str(k): _curve_metrics(model, te, cfg, context_points=k) for k in cfg.few_shot_points
        }
    return fs


def _curve_figures(de: dict, fs: dict, figdir: Path) -> list[str]:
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


def check_sim2real_settings(cfg) -> None:
    """Refuse a bad sim-to-real model or simulator setting before anything trains (the
    experiment runs last, after the main comparison)."""
    from arnp_pyro.data.simulator import SimConfig
    from arnp_pyro.models import REGISTRY
    from arnp_pyro.models.base import config_from_dict

    from .sim2real import sim_fit_config

    if cfg.sim2real_model not in REGISTRY:
        raise ValueError(f"sim2real_model {cfg.sim2real_model!r}: registered {sorted(REGISTRY)}")
    try:
        config_from_dict(REGISTRY[cfg.sim2real_model].config_cls, cfg.sim2real_model_config or {})
    except (TypeError, ValueError) as e:
        raise ValueError(f"sim2real_model_config: {e}") from None
    try:
        SimConfig(**(cfg.sim2real_sim_config or {}))
    except (TypeError, ValueError) as e:
        raise ValueError(f"sim2real_sim_config: {e}") from None
    try:
        sim_fit_config(cfg.sim2real_steps or cfg.steps, cfg.seed, cfg.sim2real_fit_config)
    except ValueError as e:
        raise ValueError(f"sim2real_{e}") from None


def sim2real_experiment(cfg, sset, out: Path, figdir: Path, progress: bool):
    """Trained on the simulator, tested on the real data, adapted with a few real scenarios;
    returns the ``sim_to_real`` section and its figure names."""
    from arnp_pyro.plotting import plot_curve

    from .sim2real import sim_to_real

    sizes = (0, 5, 25, None) if cfg.quick else (0, 5, 10, 25, 50, None)
    s2r = sim_to_real(
        sset,
        out,
        cfg.sim2real_model,
        cfg.sim2real_n_sim,
        cfg.sim2real_steps or cfg.steps,
        cfg.sim2real_finetune_steps,
        sizes,
        cfg.seed,
        cfg.num_samples,
        cfg.eval_t0_step_s,
        progress,
        regime=cfg.sim2real_regime or _site_regime(sset),
        history_s=cfg.history_s,
        horizon_s=cfg.horizon_s,
        model_config=cfg.sim2real_model_config,
        sim_config=cfg.sim2real_sim_config,
        fit_config=cfg.sim2real_fit_config,
    )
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
    return s2r, names


def reproduce(
    cfg: ReproduceConfig | None = None, out_dir="reproduce_out", progress: bool = True
) -> dict:
    """The main job, a composition of the experiments above; returns the metrics dict also
    written to ``out_dir/metrics.json`` (and ``report.md``, ``figures/``)."""
    cfg = (cfg or ReproduceConfig()).resolved()
    if cfg.sim2real:
        check_sim2real_settings(cfg)
    with torch_threads(cfg.threads or min(torch.get_num_threads(), 2)):
        return _reproduce(cfg, Path(out_dir), progress)


def _reproduce(cfg: ReproduceConfig, out: Path, progress: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    t_all = time.time()
    sset = _load_data(cfg, out)
    cfg = _with_task_seconds(cfg, sset)
    metrics = _header(cfg, sset)
    metrics["protocols"], trained = main_experiment(cfg, sset, out, progress)
    figs = comparison_figures(cfg, metrics["protocols"], trained, figdir)
    nb = _neighbour_bootstrap(trained, cfg.models, cfg.seed)
    if nb:
        metrics["neighbours_paired"] = nb
    # the paper's other claims, measured on the first protocol that ran
    main_p = next((p for p in cfg.protocols if metrics["protocols"][p]["models"]), None)
    if main_p is not None:
        metrics["data_efficiency"] = data_efficiency_experiment(cfg, sset, main_p, out, progress)
        metrics["few_shot"] = few_shot_experiment(cfg, sset, main_p, trained)
        figs.setdefault("curves", []).extend(
            _curve_figures(metrics["data_efficiency"], metrics["few_shot"], figdir)
        )
    if cfg.sim2real:
        metrics["sim_to_real"], names = sim2real_experiment(cfg, sset, out, figdir, progress)
        figs.setdefault("curves", []).extend(names)
    metrics["seconds"] = round(time.time() - t_all, 1)
    metrics["figures"] = figs
    atomic_write_bytes(out / "metrics.json", json.dumps(_jsonable(metrics), indent=2).encode())
    write_report(metrics, out / "report.md")
    return metrics


def _has_recalibration(r: dict) -> bool:
    """Whether a model's metrics hold any recalibrated calibration (evaluated runs may not)."""
    c = r.get("calibration", {})
    return bool(c.get("variance_scaled") or c.get("isotonic"))


def _has_training(r: dict) -> bool:
    """Whether a model's metrics say anything about its training (evaluated runs say nothing)."""
    t = r.get("training") or {}
    return any(t.get(k) is not None for k in ("seconds", "steps", "steps_per_second"))


def _fmt(v, nd=3):
    return "—" if v is None else f"{v:.{nd}f}"


def _ci(ci, nd=2):
    """' [lo, hi]' of an interval, '' of none."""
    return "" if not ci else f" [{ci[0]:.{nd}f}, {ci[1]:.{nd}f}]"


_GROUP_TITLES = {
    "crossing": "crossing (t0 in [-4 s, 0 s) of a change)",
    "before": "before (t0 < -4 s of a change)",
    "after": "after (t0 >= 0 of a change)",
    "keep": "lane keeping",
    "crossing_left": "crossing, left changes",
    "crossing_right": "crossing, right changes",
}


def _main_tables(metrics: dict, hs) -> list[str]:
    """The main table: forecasts whose horizon contains the crossing, per protocol."""
    lines = [
        "## Main table: the manoeuvre (forecasts whose horizon contains the crossing)",
        "",
        "Lateral errors in metres (prediction minus truth), NLL in nats per target point (both "
        "axes, all horizons), 90 % coverage of the central lateral interval at 3 s.",
        "",
    ]
    for protocol, pm in metrics["protocols"].items():
        if "skipped" in pm or not pm["models"]:
            continue
        first = next(iter(pm["models"].values()))
        n = first.get("per_phase", {}).get("crossing", {}).get("trajectory", {}).get("n_tasks")
        lines += [
            f"**Protocol `{protocol}`** ({n} forecasts)",
            "",
            "| model | lat RMSE 1 s | 2 s | 3 s | 4 s | lat mean error 3 s / 4 s | NLL | "
            "cov90 lat 3 s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, r in pm["models"].items():
            g = r.get("per_phase", {}).get("crossing")
            if not g:
                continue
            ph = g["per_horizon"]
            lines.append(
                f"| {name} | "
                + " | ".join(_fmt(ph.get(h, {}).get("lateral_rmse"), 2) for h in hs)
                + f" | {_fmt(ph.get('3', {}).get('lateral_mean_error'), 2)} / "
                f"{_fmt(ph.get('4', {}).get('lateral_mean_error'), 2)} | "
                f"{_fmt(g['trajectory']['nll_per_point'])} | "
                f"{_fmt(ph.get('3', {}).get('coverage_90'), 2)} |"
            )
        lines.append("")
        for key, what in (
            ("paired_bootstrap", "on these forecasts"),
            ("paired_bootstrap_all", "on all forecasts (every phase and lane keeping)"),
        ):
            pb = pm.get(key)
            if not pb:
                continue
            lines += [
                f"ARNP minus the best other model at each horizon, {what} (lateral RMSE, m; "
                "paired bootstrap over test scenarios, 95 % interval):",
                "",
                "| horizon | against | difference | 95 % interval | scenarios |",
                "|---|---|---|---|---|",
            ]
            lines += [
                f"| {h} s | {v['against']} | {v['difference']:+.2f} | "
                f"[{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}] | {v['n_scenarios']} |"
                for h, v in pb.items()
            ]
            lines.append("")
    return lines


def _phase_table(pm: dict, hs) -> list[str]:
    lines = [
        "### By manoeuvre phase: lateral RMSE 3 s (m) / NLL (nats per point)",
        "",
    ]
    groups = [
        g
        for g in ("all", *_GROUP_TITLES)
        if g == "all" or any(g in r.get("per_phase", {}) for r in pm["models"].values())
    ]
    lines += [
        "| model | " + " | ".join(_GROUP_TITLES.get(g, g) for g in groups) + " |",
        "|---|" + "---|" * len(groups),
    ]
    for name, r in pm["models"].items():
        cells = []
        for g in groups:
            b = r if g == "all" else r.get("per_phase", {}).get(g)
            if not b:
                cells.append("—")
                continue
            cells.append(
                f"{_fmt(b['per_horizon'].get('3', {}).get('lateral_rmse'), 2)} / "
                f"{_fmt(b['trajectory']['nll_per_point'], 2)}"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    counts = {
        g: next(iter(pm["models"].values()))
        .get("per_phase", {})
        .get(g, {})
        .get("trajectory", {})
        .get("n_tasks")
        for g in groups
        if g != "all"
    }
    lines += ["", "Forecasts per group: " + json.dumps(counts), ""]
    return lines


def _neighbour_table(metrics: dict) -> list[str]:
    """Each model with the neighbours (``causal``) and on the ego alone (``causal-ego``)."""
    pr = metrics["protocols"]
    if not all(p in pr and pr[p].get("models") for p in ("causal", "causal-ego")):
        return []
    lines = [
        "## How much the neighbours help",
        "",
        "Each model trained and tested with the side grid of surrounding vehicles (`causal`) and "
        "with every other vehicle removed (`causal-ego`, the same scenarios and forecasts). "
        "Lateral RMSE (m) at 3 s / 4 s and NLL (nats per point); all forecasts, and those whose "
        "horizon contains a crossing.",
        "",
        "| model | all: with | all: ego only | with - ego only 3 s [95 %] | 4 s [95 %] | "
        "crossing: with | crossing: ego only |",
        "|---|---|---|---|---|---|---|",
    ]
    paired = metrics.get("neighbours_paired", {})

    def diff(name, h):
        v = paired.get(name, {}).get("all", {}).get(h)
        if not v:
            return "—"
        return f"{v['difference']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}]"

    def cell(r, group):
        b = r if group == "all" else r.get("per_phase", {}).get(group)
        if not b:
            return "—"
        ph = b["per_horizon"]
        return (
            f"{_fmt(ph.get('3', {}).get('lateral_rmse'), 2)} / "
            f"{_fmt(ph.get('4', {}).get('lateral_rmse'), 2)}, "
            f"{_fmt(b['trajectory']['nll_per_point'], 2)}"
        )

    for name, r in pr["causal"]["models"].items():
        e = pr["causal-ego"]["models"].get(name)
        if e is None:
            continue
        lines.append(
            f"| {name} | {cell(r, 'all')} | {cell(e, 'all')} | {diff(name, '3')} | "
            f"{diff(name, '4')} | {cell(r, 'crossing')} | {cell(e, 'crossing')} |"
        )
    return lines + [
        "",
        "The differences are lateral RMSE with minus without the neighbours on all forecasts, "
        "with the 95 % interval of a paired bootstrap over test scenarios (negative: the "
        "neighbours help).",
        "",
    ]


def write_report(metrics: dict, path) -> None:
    lines = ["# arnp-pyro: reproduction report", ""]
    d = metrics["data"]
    lines += [
        f"Data: {d['source']}; scenarios per split {d['scenarios']}; split seed "
        f"{d['split_seed']}. Created {metrics['created']}, {metrics['seconds']} s.",
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in metrics["versions"].items()),
        "",
        "Configuration: `" + json.dumps(metrics["config"]) + "`",
        "",
    ]
    hs = ["1", "2", "3", "4"]
    task = metrics["config"]
    lines += [
        f"Task: {task.get('history_s')} s of history (context), {task.get('horizon_s')} s of "
        "horizon (targets).",
        "",
    ]
    lines += _main_tables(metrics, hs)
    lines += _neighbour_table(metrics)
    for protocol, pm in metrics["protocols"].items():
        lines += [f"## Protocol `{protocol}`", ""]
        if "skipped" in pm:
            lines += [f"Skipped: {pm['skipped']}", ""]
            continue
        lines += _phase_table(pm, hs)
        lines += intent_lines(pm.get("intent") or {}, figure=f"{protocol}_intent.png", level="###")
        lines += [
            "### Table I layout: lateral error of the predictive mean (m), NLL",
            "",
            "mu: signed mean error (prediction - truth), sigma: its standard deviation; "
            "NLL: nats per target point, both axes jointly, over all horizons (metres).",
            "",
            "| model | | 1s | 2s | 3s | 4s | NLL |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, r in pm["models"].items():
            ph = r["per_horizon"]
            nll = r["trajectory"]["nll_per_point"]
            lines.append(
                f"| {name} | mu | "
                + " | ".join(_fmt(ph.get(h, {}).get("lateral_mean_error")) for h in hs)
                + f" | {_fmt(nll)} |"
            )
            lines.append(
                "| | sigma | "
                + " | ".join(_fmt(ph.get(h, {}).get("lateral_error_std")) for h in hs)
                + " | |"
            )
        lines += [
            "",
            "### Accuracy and calibration",
            "",
            "| model | lat RMSE 1/2/3/4 s (m) | lon RMSE 4 s (m) | NLL 3 s | CRPS lat 3 s | "
            "cov50 lat 3 s | cov90 lat 3 s | ADE | FDE |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in pm["models"].items():
            ph = r["per_horizon"]
            t = r["trajectory"]
            lines.append(
                f"| {name} | "
                + " / ".join(_fmt(ph.get(h, {}).get("lateral_rmse"), 2) for h in hs)
                + f" | {_fmt(ph.get('4', {}).get('longitudinal_rmse'), 2)}"
                + f" | {_fmt(ph.get('3', {}).get('nll'))} | "
                f"{_fmt(ph.get('3', {}).get('crps_lateral'))} | "
                f"{_fmt(ph.get('3', {}).get('coverage_50'), 2)} | "
                f"{_fmt(ph.get('3', {}).get('coverage_90'), 2)} | {_fmt(t['ade'], 2)} | "
                f"{_fmt(t['fde'], 2)} |"
            )
        recal = {n: r for n, r in pm["models"].items() if _has_recalibration(r)}
        if recal:
            lines += [
                "",
                "### Recalibration (fitted on validation, measured on test), lateral, 3 s",
                "",
                "| model | cov90 before | QCE before | cov90 var-scaled | QCE var-scaled | "
                "NLL lat before | NLL lat var-scaled | cov90 isotonic | QCE isotonic |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
        for name, r in recal.items():
            c = r["calibration"]
            b = c["before"].get("3", {})
            v = c.get("variance_scaled", {}).get("3", {})
            i = c.get("isotonic", {}).get("3", {})
            ph = r["per_horizon"].get("3", {})
            lines.append(
                f"| {name} | {_fmt(b.get('coverage_90_lateral'), 2)} | "
                f"{_fmt(b.get('qce_lateral'))} | {_fmt(v.get('coverage_90_lateral'), 2)} | "
                f"{_fmt(v.get('qce_lateral'))} | {_fmt(ph.get('nll_lateral'))} | "
                f"{_fmt(v.get('nll_lateral'))} | {_fmt(i.get('coverage_90_lateral'), 2)} | "
                f"{_fmt(i.get('qce_lateral'))} |"
            )
        trained = {n: r for n, r in pm["models"].items() if _has_training(r)}
        if trained:
            lines += [
                "",
                "### Training",
                "",
                "| model | seconds | steps | steps/s | reused |",
                "|---|---|---|---|---|",
            ]
        for name, r in trained.items():
            t = r["training"]
            lines.append(
                f"| {name} | {t.get('seconds')} | {t.get('steps')} | "
                f"{t.get('steps_per_second')} | {t.get('reused')} |"
            )
        lines.append("")
    for key, title, xl in (
        ("data_efficiency", "Data efficiency", "training scenarios"),
        ("few_shot", "Few-shot adaptation", "context points"),
    ):
        block = metrics.get(key)
        if not block:
            continue
        lines += [
            f"## {title} (protocol `{block['protocol']}`)",
            "",
            f"| model | {xl} | lateral RMSE 3 s | NLL per point |",
            "|---|---|---|---|",
        ]
        for m, v in block["models"].items():
            for k, r in v.items():
                lines.append(
                    f"| {m} | {k} | {_fmt(r['lateral_rmse_3s'])} | {_fmt(r['nll_per_point'])} |"
                )
        lines.append("")
    s2r = metrics.get("sim_to_real")
    if s2r:
        lines += [
            f"## Sim-to-real ({s2r['model']}, protocol `{s2r['protocol']}`)",
            "",
            f"Trained on {s2r['n_sim_scenarios']} simulated scenarios of the simulator's "
            f"`{s2r.get('regime', 'i80')}` regime "
            + (
                "(with their neighbours, like the real data)"
                if s2r.get("simulated_neighbours")
                else "(ego-only, like the real files)"
            )
            + (
                f", model settings `{json.dumps(s2r['model_config'])}`"
                if s2r.get("model_config")
                else ""
            )
            + (
                f", simulator settings `{json.dumps(s2r['sim_config'])}`"
                if s2r.get("sim_config")
                else ""
            )
            + (
                f", training settings `{json.dumps(s2r['fit_config'])}`"
                if s2r.get("fit_config")
                else ""
            )
            + ", evaluated on the real test scenarios "
            f"{s2r['real_scenarios']}.",
            "",
            "| real training scenarios | variant | lateral RMSE 1/2/3/4 s (m) | "
            "cov90 3 s [95 % interval over test scenarios] | NLL per point |",
            "|---|---|---|---|---|",
        ]
        for n, row in s2r["curves"].items():
            for variant, r in row.items():
                if variant == "sim" and n != next(iter(s2r["curves"])):
                    continue
                lines.append(
                    f"| {n} | {variant} | "
                    + " / ".join(_fmt(r["lateral_rmse"].get(h), 2) for h in hs)
                    # three decimals: 0.796 is not 0.80
                    + f" | {_fmt(r['coverage_90_3s'])}{_ci(r.get('coverage_90_3s_ci95'))}"
                    f" | {_fmt(r['nll_per_point'])} |"
                )
        lines.append("")
    figs = [f for v in metrics.get("figures", {}).values() for f in v]
    if figs:
        lines += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]
    atomic_write_bytes(path, "\n".join(lines).encode())


def evaluate_runs(
    runs: list,
    data,
    out_dir,
    num_samples: int = 32,
    seed: int = 0,
    split: str = "test",
    device: str = "cpu",
) -> dict:
    """Evaluate existing run directories on any readable data set (``arnp evaluate``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sset = load_any(data)
    if split != "all":
        if not set(sset.scenarios["split"]) >= {split}:
            sset = sset.with_split(seed=seed)
        sset = sset.split(split)
    metrics = {
        "schema_version": 2,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": {"runs": [str(r) for r in runs], "data": str(data), "split": split},
        "versions": {"arnp-pyro": __version__},
        "protocols": {},
        "data": {
            "source": str(data),
            "scenarios": {split: len(sset)},
            "split_seed": seed,
            "has_neighbours": sset.has_neighbours,
        },
    }
    t = time.time()
    for run in runs:
        model, tc, cfg = load_run(run, device=device)
        tc.eval_t0_step_s = 0.5
        pm = metrics["protocols"].setdefault(tc.protocol, {"models": {}})
        try:
            tasks = TaskSet(sset, tc)
        except SchemaError as e:
            pm.setdefault("skipped_runs", {})[str(run)] = str(e)
            continue
        res = evaluate(model, tasks, None, num_samples, seed)
        res.pop("_forecasts")
        pm["models"][f"{cfg['model']}"] = {**_jsonable(res), "training": {"run": str(run)}}
    metrics["seconds"] = round(time.time() - t, 1)
    atomic_write_bytes(out / "metrics.json", json.dumps(_jsonable(metrics), indent=2).encode())
    write_report(metrics, out / "report.md")
    return metrics


# keep the name used by the horizon helpers importable from here
_ = horizon_index
