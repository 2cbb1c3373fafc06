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
  ``energy_score_trajectory``); ``calibration`` (``before``, ``variance_scaled``, ``isotonic``,
  ``conformal_90``: split-conformal spread factors fitted on validation);
  ``training`` (``seconds``, ``steps``, ``steps_per_second``, ``reused``);
  ``per_phase.<group>`` (``crossing``: t0 in [-horizon, 0) of a change, the paper's manoeuvre;
  ``before``, ``after``, ``keep``, ``crossing_left``, ``crossing_right``) with ``per_horizon``
  and ``trajectory`` as above;
* ``protocols.<p>.skipped``: reason, where a protocol could not run;
* ``data_efficiency``: per model, per number of training scenarios, lateral RMSE at 3 s and NLL;
* ``few_shot``: per model, per number of context points, lateral RMSE at 3 s and NLL.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import torch

from arnp_pyro import __version__
from arnp_pyro.data import Normalizer, ScenarioSet, SchemaError, TaskSet
from arnp_pyro.inference.checkpoint import load_run
from arnp_pyro.inference.compare import paired_bootstrap
from arnp_pyro.inference.diagnostics import arviz_versions
from arnp_pyro.inference.evaluate import collect, evaluate
from arnp_pyro.inference.intent import intent_summary, plot_intent_of
from arnp_pyro.inference.svi import FitConfig, torch_threads
from arnp_pyro.models.rkhs import RKHSConfig

from .common import (
    MAX_SAMPLES,
    MAX_SCENARIOS,
    MAX_STEPS,
    PROTOCOLS,
    JobSettings,
    all_models,
    call,
    fit_fields,
    job_fit_config,
    jsonable,
    load_data,
    per_process,
    public,
    read_tuned,
    run_longest_first,
    run_parallel,
    site_regime,
    start_parallel,
    task_sets,
    train_or_reuse,
    with_task_seconds,
    worker_pool,
    worker_threads,
    write_json,
)
from .reproduce_figures import (
    PIT_SETTING,
    by_horizon,
    curve_figures,
    draw_pit_figure,
    pit_figure_jobs,
    protocol_figures,
    sim_to_real_figures,
)
from .reproduce_report import setting_note, write_report

__all__ = [
    "ReproduceConfig",
    "reproduce",
    "main_experiment",
    "main_jobs",
    "main_results",
    "comparison_numbers",
    "comparison_figures",
    "data_efficiency_experiment",
    "efficiency_jobs",
    "efficiency_results",
    "few_shot_experiment",
    "sim2real_experiment",
    "write_report",
]


#: the two sizes of ``arnp reproduce``: a field left at None takes its value from the size chosen
#: (``--quick``: under five minutes on two cores; full: the paper-scale run)
PROFILES = {
    "quick": dict(
        n_scenarios=120,
        steps=60,
        num_samples=16,
        eval_t0_step_s=2.0,
        data_efficiency=(20, 80),
        data_efficiency_steps=60,
        sim2real_n_scenarios=150,
        sim2real_finetune_steps=100,
        # 1000 inducing points, not 1500: half the RKHS fit's time, and on the quick run's
        # tasks its test lateral RMSE at 3 s moves by at most 0.004 m (docs/performance.md)
        model_settings={"rkhs": {"max_exact": 1000}},
    ),
    "full": dict(
        n_scenarios=1000,
        steps=3000,
        num_samples=32,
        eval_t0_step_s=0.5,
        data_efficiency=(25, 50, 100, 200, 400, 700),
        data_efficiency_steps=1500,
        sim2real_n_scenarios=600,
        sim2real_finetune_steps=500,
        model_settings={},
    ),
}


def _sized(text: str, key: str) -> dict:
    """Field metadata whose help names the value of each size."""
    q, f = PROFILES["quick"][key], PROFILES["full"][key]
    show = (lambda v: ",".join(map(str, v))) if isinstance(q, tuple) else str
    return {"help": f"{text} (default: {show(f)}; --quick {show(q)})"}


@dataclass
class ReproduceConfig(JobSettings):
    """Settings of ``arnp reproduce``: the shared ones (:class:`JobSettings`) and the job's own;
    a field left at None takes its value from :data:`PROFILES`."""

    quick: bool = field(default=False, metadata={"help": "the small setting (< 5 min, 2 cores)"})
    n_scenarios: int | None = field(
        default=None,
        metadata={**_sized("simulated scenarios", "n_scenarios"), "range": (3, MAX_SCENARIOS)},
    )
    models: tuple = field(default_factory=all_models, metadata={"help": "registry names"})
    protocols: tuple = field(
        default=("causal", "paper"), metadata={"help": f"of {', '.join(PROTOCOLS)}"}
    )
    steps: int | None = field(
        default=None,
        metadata={**_sized("SVI steps of each model", "steps"), "range": (1, MAX_STEPS)},
    )
    lr: float = field(
        default=FitConfig.lr, metadata={"help": "learning rate", "range": (0.0, math.inf)}
    )
    # a None here takes the profile's value (the shared defaults are the quick ones)
    num_samples: int | None = field(
        default=None,
        metadata={**_sized("predictive samples", "num_samples"), "range": (1, MAX_SAMPLES)},
    )
    eval_t0_step_s: float | None = field(
        default=None,
        metadata={
            **_sized("seconds between evaluated forecast times", "eval_t0_step_s"),
            "range": (0.0, math.inf),
        },
    )
    data_efficiency: tuple | None = field(
        default=None,
        metadata=_sized("training-set sizes of the data-efficiency curve", "data_efficiency"),
    )
    data_efficiency_models: tuple = ("arnp", "rmin", "cv")
    data_efficiency_steps: int | None = field(
        default=None,
        metadata={**_sized("their SVI steps", "data_efficiency_steps"), "range": (1, MAX_STEPS)},
    )
    model_settings: dict | None = field(
        default=None,
        metadata=_sized(
            "model settings by registry name (a tuned.json's over them)", "model_settings"
        ),
    )
    few_shot_points: tuple = (0, 1, 2, 5, 10, 20, 31)
    few_shot_models: tuple = ("arnp", "anp", "rmin", "cv")
    reuse: bool = field(default=True, metadata={"help": "reuse finished runs of the same settings"})
    figures: bool = field(
        default=True, metadata={"help": "draw the figures (without: the numbers and report alone)"}
    )
    workers: int = field(
        default=1,
        metadata={
            "help": "processes training and evaluating the models side by side",
            "range": (1, 1024),
        },
    )
    sim2real: bool = field(
        default=False,
        metadata={"help": "with --data: also train on simulated data and adapt to the real set"},
    )
    sim2real_model: str = "arnp"
    sim2real_n_scenarios: int | None = field(
        default=None,
        metadata={
            **_sized("simulated scenarios behind --sim2real", "sim2real_n_scenarios"),
            "range": (3, MAX_SCENARIOS),
        },
    )
    sim2real_finetune_steps: int | None = field(
        default=None,
        metadata={
            **_sized("SVI steps of its fine-tuning", "sim2real_finetune_steps"),
            "range": (1, MAX_STEPS),
        },
    )
    sim2real_regime: str | None = None  # simulator regime; default: the data's site (us101/i80)
    sim2real_steps: int | None = field(
        default=None,
        metadata={
            "help": "SVI steps of the simulator-trained and real-only models (--steps)",
            "range": (1, MAX_STEPS),
        },
    )
    sim2real_model_config: dict | None = field(
        default=None, metadata={"help": "its model settings, e.g. '{\"latent\": false}'"}
    )
    sim2real_sim_config: dict | None = field(
        default=None, metadata={"help": "SimConfig overrides of its simulated set"}
    )
    sim2real_fit_config: dict | None = field(
        default=None, metadata={"help": "FitConfig overrides of its training from scratch"}
    )

    def resolved(self) -> ReproduceConfig:
        q = self.quick
        d = dict(asdict(self))
        for k, v in PROFILES["quick" if q else "full"].items():
            if d[k] is None:
                d[k] = v
        if q and self.few_shot_points == ReproduceConfig.few_shot_points:
            d["few_shot_points"] = (0, 10, 31)
        if q and self.data_efficiency_models == ReproduceConfig.data_efficiency_models:
            d["data_efficiency_models"] = ("arnp", "cv")
        return ReproduceConfig(**d)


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


def _curve_metrics(model, tasks, cfg, context_points=None) -> dict:
    from arnp_pyro.inference.metrics import horizon_metrics

    f = collect(model, tasks, cfg.num_samples, cfg.seed, context_points=context_points)
    ph = horizon_metrics(f.loc, f.scale, f.samples, f.y, f.mask, f.lead, (3.0,))
    from arnp_pyro.inference.metrics import trajectory_metrics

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
        "config": jsonable(asdict(cfg)),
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
        "setting": setting_note(cfg, PROFILES["full"]),
    }


def _job_tasks(cfg: ReproduceConfig, out: Path, protocol: str, sset=None) -> list:
    """The train, val and test task sets of ``protocol``, built once per process: every job of
    this process reads them (``sset`` given, or read again from ``cfg.data`` or the job's cache
    in a worker)."""

    def make():
        data = sset if sset is not None else load_data(cfg.data, cfg.n_scenarios, cfg.seed,
                                                       out / "data")  # fmt: skip
        return task_sets(data, cfg, protocol)

    return per_process(("tasks", *_data_key(cfg, out), protocol, cfg.history_s, cfg.horizon_s,
                        cfg.eval_t0_step_s), make)  # fmt: skip


def _data_key(cfg: ReproduceConfig, out: Path) -> tuple:
    """What decides a job's data set: its file, or the simulated set of its size and seed."""
    return (str(out), cfg.data, cfg.n_scenarios, cfg.seed)


def main_job(protocol: str, name: str, cfg: ReproduceConfig, out: Path, threads: int,
             normalizer=None, sset: ScenarioSet | None = None) -> dict:  # fmt: skip
    """One model under one protocol, trained (or reused) and evaluated on the test split, in
    this process or a worker (``sset`` read again from ``cfg.data`` or the job's cache when not
    given): ``{"training", "result"}`` (the result with its forecasts), or ``{"skipped"}``
    where the protocol does not apply to the data."""
    torch.set_num_threads(threads)
    try:
        tr, va, te = _job_tasks(cfg, out, protocol, sset)
    except SchemaError as e:
        return {"skipped": str(e)}
    fcfg = job_fit_config(cfg.steps, cfg.batch_size, cfg.lr, cfg.seed)
    t = read_tuned(cfg.tuned).get(name, {})
    overrides = {**cfg.model_settings.get(name, {}), **t.get("model", {})}
    model, info = train_or_reuse(
        name,
        out / "runs" / protocol / name,
        tr,
        va,
        replace(fcfg, **fit_fields(t.get("fit", {}), fcfg.steps)),
        seed=cfg.seed,
        device=cfg.device,
        reuse=cfg.reuse,
        model_overrides=overrides,
        normalizer=normalizer,
    )
    result = evaluate(model, te, va, cfg.num_samples, cfg.seed)
    pit = None
    if cfg.figures:  # its PIT figure drawn here, beside the other jobs, from its own forecasts
        jobs = pit_figure_jobs(protocol, {name: result["_forecasts"]}, out / "figures",
                               PIT_SETTING["quick" if cfg.quick else "full"])  # fmt: skip
        pit = draw_pit_figure(*jobs[0])
    return {"training": info, "result": result, "pit_figure": pit}


def _normalizers(cfg: ReproduceConfig, sset: ScenarioSet, out: Path) -> dict:
    """Per protocol, the normaliser that ``fit`` computes from its training split (the same
    for every model of the protocol, so computed once)."""
    norms = {}
    for p in cfg.protocols:
        try:
            tr = _job_tasks(cfg, out, p, sset)[0]
        except SchemaError:
            continue  # the protocol does not apply: its jobs say so
        norms[p] = Normalizer.fit(tr, seed=cfg.seed)
    return norms


def main_jobs(cfg: ReproduceConfig, sset: ScenarioSet, out: Path) -> list[tuple]:
    """The arguments of :func:`main_job` for every model under every protocol (the data left
    for a worker to read from the job's cache)."""
    threads = cfg.threads or worker_threads(cfg.workers)  # the same for any worker count
    norms = _normalizers(cfg, sset, out)  # one per protocol, shared by its models
    extra = () if cfg.workers > 1 else (sset,)
    return [(p, m, cfg, out, threads, norms.get(p), *extra)
            for p in cfg.protocols for m in cfg.models]  # fmt: skip


def main_results(cfg: ReproduceConfig, sset: ScenarioSet, out: Path, jobs: list, done: list):
    """The ``protocols`` section, ``trained``: ``(protocol, model) -> (model, forecasts, test
    tasks)`` for the experiments that build on it, and the PIT figures the jobs drew (protocol
    -> names), from :func:`main_job`'s results."""
    section = {p: {"models": {}} for p in cfg.protocols}
    trained, tests, pit = {}, {}, {}
    for (protocol, name, *_), r in zip(jobs, done, strict=True):
        pm = section[protocol]
        if "skipped" in r:
            pm["skipped"] = r["skipped"]
            continue
        if protocol not in tests:
            tests[protocol] = _job_tasks(cfg, out, protocol, sset)[2]
        res = r["result"]
        model, _, _ = load_run(out / "runs" / protocol / name, device=cfg.device)
        trained[(protocol, name)] = (model, res.pop("_forecasts"), tests[protocol])
        pm["models"][name] = {**jsonable(public(res)), "training": r["training"]}
        if r.get("pit_figure"):
            pit.setdefault(protocol, []).append(r["pit_figure"])
    return section, trained, pit


def main_experiment(cfg: ReproduceConfig, sset: ScenarioSet, out: Path, progress: bool):
    """Every model under every protocol, trained (or reused) and evaluated on the test split,
    in ``cfg.workers`` processes (each job seeds itself: the same numbers for any count):
    :func:`main_results` of :func:`main_jobs`."""
    jobs = main_jobs(cfg, sset, out)
    done = run_parallel(main_job, jobs, cfg.workers, "reproduce", progress)
    return main_results(cfg, sset, out, jobs, done)


def _forecasts_of(cfg, trained: dict, protocol: str) -> dict:
    """model -> test forecasts of ``protocol``, in the order of ``cfg.models``."""
    return {n: trained[(protocol, n)][1] for n in cfg.models if (protocol, n) in trained}


def comparison_numbers(cfg, section: dict, trained: dict) -> None:
    """Per protocol, added to ``section``: ARNP against the best other model (paired bootstrap
    on the crossing forecasts and on all) and, where all three outcomes are open at t0 (every
    protocol but ``paper``, which presupposes a target lane), each model's intent summary."""
    for protocol in cfg.protocols:
        fc = _forecasts_of(cfg, trained, protocol)
        if not fc:
            continue
        if protocol != "paper":
            intent = {n: intent_summary(f) for n, f in fc.items()}
            if any(v["mass_correct"] is not None for v in intent.values()):  # forecasts at t0
                section[protocol]["intent"] = intent
        for key, group in (("paired_bootstrap", "crossing"), ("paired_bootstrap_all", "all")):
            paired = _paired_against_best(section[protocol]["models"], fc, cfg.seed, group=group)
            if paired:
                section[protocol][key] = paired


def _figure_results(section: dict, names) -> dict:
    """The parts of each model's results (``section["models"]``) that its protocol's figures
    draw, keyed by horizon as floats."""
    res = {}
    for n in names:
        r = section["models"][n]
        cal = r["calibration"]
        res[n] = {
            "per_horizon": by_horizon(r["per_horizon"]),
            "calibration": {k: by_horizon(cal[k]) for k in ("before", "isotonic") if k in cal},
            "intent_3s": r.get("intent_3s"),
            "per_phase": {
                g: {"per_horizon": by_horizon(v["per_horizon"])}
                for g, v in r.get("per_phase", {}).items()
            },
        }
    return res


def _test_tasks(cfg: ReproduceConfig, out: Path, protocol: str):
    """A protocol's test tasks, read in a worker from the job's cache."""
    return _job_tasks(cfg, out, protocol, None)[2]


def figure_job(protocol: str, res: dict, fc: dict, figdir: Path, pit: tuple, seed: int,
               pit_names: list, tasks) -> list[str]:  # fmt: skip
    """The figures of one protocol (:func:`protocol_figures` and, where all three outcomes are
    open at t0, the intent figure) from its models' results ``res`` and forecasts ``fc`` on
    the test ``tasks`` (or a function that reads them, in a worker); their names."""
    tasks = tasks() if callable(tasks) else tasks
    names = protocol_figures(protocol, res, fc, figdir, tasks, pit, pit_names=pit_names)
    if protocol != "paper":  # all three outcomes are open at t0 only without a target lane
        name = f"{protocol}_intent.png"
        title = f"predictive samples 3 s ahead from t0 = -2 s ({protocol})"
        if plot_intent_of(fc, figdir / name, title, seed=seed):
            names.append(name)
    return names


def comparison_figure_jobs(cfg, section: dict, trained: dict, figdir: Path, pit_drawn: dict,
                           out: Path | None = None) -> list[tuple]:  # fmt: skip
    """The arguments of :func:`figure_job` for every protocol with forecasts: its models'
    results (``section``) and forecasts, the PIT figures already drawn (``pit_drawn``,
    protocol -> names) and its test tasks (where ``cfg.workers`` > 1, read by the worker from
    the cache of the job writing to ``out``)."""
    pit = PIT_SETTING["quick" if cfg.quick else "full"]
    jobs = []
    for p in cfg.protocols:
        fc = _forecasts_of(cfg, trained, p)
        if not fc:
            continue
        tasks = (next(trained[(p, n)][2] for n in fc) if cfg.workers == 1
                 else partial(_test_tasks, cfg, out, p))  # fmt: skip
        jobs.append((p, _figure_results(section[p], fc), fc, figdir, pit, cfg.seed,
                     pit_drawn.get(p, []), tasks))  # fmt: skip
    return jobs


def comparison_figures(cfg, section: dict, trained: dict, figdir: Path) -> dict:
    """Per protocol, the figures of its models' results (``section``) and forecasts, the PIT
    figures among them, drawn in this process. Returns the figure names per protocol."""
    pit = PIT_SETTING["quick" if cfg.quick else "full"]
    pit_drawn = {p: [draw_pit_figure(*j) for j in
                     pit_figure_jobs(p, _forecasts_of(cfg, trained, p), figdir, pit)]
                 for p in cfg.protocols}  # fmt: skip
    jobs = comparison_figure_jobs(cfg, section, trained, figdir, pit_drawn)
    return {j[0]: figure_job(*j) for j in jobs}


def efficiency_job(protocol: str, name: str, n: int, cfg: ReproduceConfig, out: Path,
                   threads: int, sset: ScenarioSet | None = None) -> dict:  # fmt: skip
    """One point of the data-efficiency curve: ``name`` trained on the first ``n`` training
    scenarios (or reused), its lateral RMSE at 3 s and NLL on the test split."""
    torch.set_num_threads(threads)
    if sset is None:
        sset = per_process(("data", *_data_key(cfg, out)), lambda: load_data(
            cfg.data, cfg.n_scenarios, cfg.seed, out / "data"))  # fmt: skip
    _, va, te = _job_tasks(cfg, out, protocol, sset)
    train_set = sset.split("train")  # the task builder removes the neighbours in causal-ego
    ids = list(train_set.scenarios["scenario_id"])
    model, _ = train_or_reuse(
        name,
        out / "runs" / "data_efficiency" / f"{name}-{n}",
        TaskSet(train_set.subset(ids[:n]), te.config),
        va,
        job_fit_config(cfg.data_efficiency_steps, cfg.batch_size, cfg.lr, cfg.seed),
        seed=cfg.seed,
        device=cfg.device,
        reuse=cfg.reuse,
        model_overrides=cfg.model_settings.get(name),
    )
    return _curve_metrics(model, te, cfg)


def efficiency_jobs(cfg, sset, protocol: str, out: Path) -> list[tuple]:
    """The arguments of :func:`efficiency_job` for every point of the data-efficiency curve."""
    n_train = int((sset.scenarios["split"] == "train").sum())
    sizes = [n for n in cfg.data_efficiency if n <= n_train]
    names = [m for m in cfg.data_efficiency_models if m in cfg.models]
    threads = cfg.threads or worker_threads(cfg.workers)  # the same for any worker count
    extra = () if cfg.workers > 1 else (sset,)
    return [(protocol, name, n, cfg, out, threads, *extra) for name in names for n in sizes]


def efficiency_results(cfg, protocol: str, jobs: list, done: list) -> dict:
    """The ``data_efficiency`` section from :func:`efficiency_job`'s results."""
    names = [m for m in cfg.data_efficiency_models if m in cfg.models]
    de = {"protocol": protocol, "models": {name: {} for name in names}}
    for (_, name, n, *_), r in zip(jobs, done, strict=True):
        de["models"][name][str(n)] = r
    return de


def data_efficiency_experiment(cfg, sset, protocol: str, out: Path, progress: bool) -> dict:
    """Lateral RMSE at 3 s and NLL against the number of training scenarios (in
    ``cfg.workers`` processes)."""
    jobs = efficiency_jobs(cfg, sset, protocol, out)
    done = run_parallel(efficiency_job, jobs, cfg.workers, "data efficiency", progress)
    return efficiency_results(cfg, protocol, jobs, done)


def few_shot_experiment(cfg, sset, protocol: str, trained: dict) -> dict:
    """The main models of ``protocol`` given only the last k context points."""
    te = next(iter(trained[(protocol, n)][2] for n in cfg.models if (protocol, n) in trained))
    fs = {"protocol": protocol, "models": {}}
    for name in [m for m in cfg.few_shot_models if (protocol, m) in trained]:
        model = trained[(protocol, name)][0]
        fs["models"][name] = {
            str(k): _curve_metrics(model, te, cfg, context_points=k) for k in cfg.few_shot_points
        }
    return fs


def _refuse_model_config(name: str, settings: dict, label: str) -> None:
    """``ValueError("LABEL: why")`` where the config of the registered model ``name`` refuses
    ``settings``."""
    from arnp_pyro.models import REGISTRY
    from arnp_pyro.models.base import config_from_dict

    try:
        config_from_dict(REGISTRY[name].config_cls, settings)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{label}: {e}") from None


def check_model_settings(settings: dict) -> None:
    """Refuse model settings (``--model-settings``) of a model not registered, or that its
    config refuses, before any work."""
    from arnp_pyro.models import REGISTRY

    for name, kv in settings.items():
        if name not in REGISTRY:
            raise ValueError(f"model_settings: {name!r} is not a registered model "
                             f"(registered: {', '.join(sorted(REGISTRY))})")  # fmt: skip
        if not isinstance(kv, dict):
            raise ValueError(f"model_settings[{name!r}]: a JSON object of its settings, got {kv!r}")
        _refuse_model_config(name, kv, f"model_settings[{name!r}]")


def check_sim2real_settings(cfg) -> None:
    """Refuse a bad sim-to-real model or simulator setting before anything trains (the
    experiment runs last, after the main comparison)."""
    from arnp_pyro.data.simulator import SimConfig
    from arnp_pyro.models import REGISTRY

    from .sim2real import sim_fit_config

    if cfg.sim2real_model not in REGISTRY:
        raise ValueError(f"sim2real_model {cfg.sim2real_model!r}: registered {sorted(REGISTRY)}")
    _refuse_model_config(cfg.sim2real_model, cfg.sim2real_model_config or {},
                         "sim2real_model_config")  # fmt: skip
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
    from .sim2real import sim_to_real

    sizes = (0, 5, 25, None) if cfg.quick else (0, 5, 10, 25, 50, None)
    s2r = sim_to_real(
        sset,
        out,
        cfg.sim2real_model,
        cfg.sim2real_n_scenarios,
        cfg.sim2real_steps or cfg.steps,
        cfg.sim2real_finetune_steps,
        sizes,
        cfg.seed,
        cfg.num_samples,
        cfg.eval_t0_step_s,
        progress,
        regime=cfg.sim2real_regime or site_regime(sset),
        history_s=cfg.history_s,
        horizon_s=cfg.horizon_s,
        model_config=cfg.sim2real_model_config,
        sim_config=cfg.sim2real_sim_config,
        fit_config=cfg.sim2real_fit_config,
    )
    return s2r, sim_to_real_figures(s2r, figdir) if cfg.figures else []


def reproduce(
    cfg: ReproduceConfig | None = None, out_dir="reproduce_out", progress: bool = True
) -> dict:
    """The main job, a composition of the experiments above; returns the metrics dict also
    written to ``out_dir/metrics.json`` (and ``report.md``, ``figures/``)."""
    cfg = (cfg or ReproduceConfig()).resolved()
    check_model_settings(cfg.model_settings)
    if cfg.sim2real:
        check_sim2real_settings(cfg)
    with torch_threads(cfg.threads or min(torch.get_num_threads(), 2)):
        return _reproduce(cfg, Path(out_dir), progress)


class _Stages:
    """Wall seconds of each named step of a job (``metrics["stage_seconds"]``)."""

    def __init__(self):
        self.seconds: dict = {}
        self._t = time.time()

    def done(self, name: str) -> None:
        now = time.time()
        self.seconds[name] = round(self.seconds.get(name, 0.0) + now - self._t, 1)
        self._t = now


#: rough cost of a step of each model beside one of the NP's (from the quick run's training
#: seconds of 2026-12-25, docs/log/performance.md); models not named fit in a second or two
_STEP_COST = {"arnp": 2.5, "anp": 1.7, "rmin": 1.5, "np": 1.0, "lstm": 0.7}


def _job_cost(job: tuple) -> float:
    """An estimate of a job's seconds for :func:`run_longest_first` (the order of the jobs, not
    their results, depends on it): steps times the model's step cost; RKHS's closed-form fit
    grows with the training tasks instead."""
    fn, protocol, name, *rest = job
    cfg = rest[1] if fn is efficiency_job else rest[0]
    steps = cfg.data_efficiency_steps if fn is efficiency_job else cfg.steps
    if name == "rkhs":  # the Nystrom products grow with the square of the inducing points
        m = cfg.model_settings.get("rkhs", {}).get("max_exact", RKHSConfig.max_exact)
        return 0.1 * cfg.n_scenarios * min(1.0, m / RKHSConfig.max_exact) ** 2
    return 0.04 * steps * _STEP_COST.get(name, 0.0)


def _reproduce(cfg: ReproduceConfig, out: Path, progress: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    t_all = time.time()
    st = _Stages()
    sset = load_data(cfg.data, cfg.n_scenarios, cfg.seed, out / "data")
    cfg = with_task_seconds(cfg, sset)
    metrics = _header(cfg, sset)
    st.done("data")
    # one pool for the trainings of the main table and of the data-efficiency curve (on the
    # first protocol that applies), so that no worker waits for another at a barrier
    mjobs = main_jobs(cfg, sset, out)
    applies = {j[0] for j in mjobs if j[5] is not None}  # a normaliser: the protocol applies
    main_p = next((p for p in cfg.protocols if p in applies), None)
    djobs = efficiency_jobs(cfg, sset, main_p, out) if main_p is not None else []
    jobs = [(main_job, *j) for j in mjobs] + [(efficiency_job, *j) for j in djobs]
    with worker_pool(cfg.workers) as pool:  # one pool: its workers' imports and caches kept
        done = run_longest_first(call, jobs, _job_cost, cfg.workers, "reproduce", progress, pool)
        metrics["protocols"], trained, pit = main_results(cfg, sset, out, mjobs,
                                                          done[: len(mjobs)])  # fmt: skip
        st.done("train_and_evaluate")
        # the protocols' figures drawn by the workers while this process does the numbers
        fjobs = []
        if cfg.figures:
            fjobs = comparison_figure_jobs(cfg, metrics["protocols"], trained, figdir, pit, out)
        figures_done = start_parallel(figure_job, fjobs, pool)
        comparison_numbers(cfg, metrics["protocols"], trained)
        nb = _neighbour_bootstrap(trained, cfg.models, cfg.seed)
        if nb:
            metrics["neighbours_paired"] = nb
        st.done("paired")
        if main_p is not None:  # the paper's other claims, measured on the first protocol
            metrics["data_efficiency"] = efficiency_results(cfg, main_p, djobs,
                                                            done[len(mjobs) :])  # fmt: skip
            metrics["few_shot"] = few_shot_experiment(cfg, sset, main_p, trained)
        figs = dict(zip([j[0] for j in fjobs], figures_done(), strict=True))
        if main_p is not None and cfg.figures:
            figs.setdefault("curves", []).extend(
                curve_figures(metrics["data_efficiency"], metrics["few_shot"], figdir)
            )
        st.done("few_shot_and_figures")  # one stage: the two run side by side
    if cfg.sim2real:
        metrics["sim_to_real"], names = sim2real_experiment(cfg, sset, out, figdir, progress)
        if names:
            figs.setdefault("curves", []).extend(names)
        st.done("sim_to_real")
    metrics["seconds"] = round(time.time() - t_all, 1)
    metrics["stage_seconds"] = st.seconds
    metrics["figures"] = figs
    write_json(out / "metrics.json", metrics)
    write_report(metrics, out / "report.md")
    return metrics
