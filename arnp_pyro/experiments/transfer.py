"""Transfer: does the simulator, fitted to a real site, feed a model of that site?

For one real site (``data``: any set :func:`arnp_pyro.data.load_any` reads) the job

1. fits the simulator to the site's training split (:func:`~arnp_pyro.data.simulator.fit.
   fit_simulator`; kept in ``sim_fit.json``);
2. simulates ``pretrain_sizes`` scenarios with the fitted settings (ego-only where the site has
   no neighbours), each set once;
3. trains, for each seed and learned model: ``real`` (the site's training split alone),
   ``simN`` (the N simulated scenarios alone: zero-shot on the site) and ``simN+ft`` (``simN``
   fine-tuned on the site's training split, early-stopped on its validation split: the best
   validation checkpoint); each pretrained run is reused by every fine-tuning that starts
   from it, and every run by a rerun (resumable); with ``real_sizes``, the learning curve on
   real data extended by simulation: ``real@N`` and ``simM+ft@N`` on N real training scenarios
   (nested subsets; BLR on the same ones), the pretrainings shared with the whole split's;
4. fits the floors (``floors``: BLR, RKHS, CV) on the site's training split with its validation
   split, as the neural models are;
5. scores every variant on the site's test split: lateral RMSE, NLL and 90 % / 50 % coverage at
   3 s on all forecasts, on the crossings and on the keeps, the forecasts of all seeds pooled
   (each scenario resampled with all its seeds' forecasts), with paired intervals over test
   scenarios against BLR, CV and the model trained on the real split alone.

Trainings run in ``workers`` processes (the pretrainings and real-only runs first, then the
fine-tunings); the results do not depend on the worker count.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from arnp_pyro.data import ScenarioFolder, ScenarioSet
from arnp_pyro.data.simulator.fit import fit_simulator
from arnp_pyro.inference.checkpoint import load_run
from arnp_pyro.inference.compare import paired_bootstrap
from arnp_pyro.inference.conditional import GROUPS, forecast_group, manoeuvre_scores
from arnp_pyro.inference.evaluate import Forecasts, collect
from arnp_pyro.inference.svi import FINETUNE_LR, FitConfig, fit_config_for

from .common import (
    MAX_SCENARIOS,
    MAX_STEPS,
    JobSettings,
    fit_or_reuse,
    job_fit_config,
    jsonable,
    load_data,
    nested_train_order,
    per_process,
    run_parallel,
    task_sets,
    train_or_reuse,
    with_task_seconds,
    worker_threads,
    write_json,
)
from .sim2real import simulated_set

__all__ = [
    "TransferConfig",
    "transfer",
    "concat_forecasts",
    "transfer_report",
    "paired_refs",
    "curve_table",
    "real_size",
    "HORIZON",
]

HORIZON = 3.0  # s: the lead time of the tables


@dataclass
class TransferConfig(JobSettings):
    """Settings of ``arnp transfer``: the shared ones (:class:`JobSettings`) and its own."""

    models: tuple = field(default=("arnp",), metadata={"help": "learned models (registry names)"})
    floors: tuple = field(default=("blr", "rkhs", "cv"), metadata={"help": "floors, fitted on "
                          "the real training split"})  # fmt: skip
    seeds: tuple = field(default=(0,), metadata={"help": "training seeds (comma-separated)"})
    pretrain_sizes: tuple = field(
        default=(1000,), metadata={"help": "simulated scenarios of each pretraining"}
    )
    steps: int = field(
        default=3000,
        metadata={"help": "SVI steps of a training from scratch", "range": (1, MAX_STEPS)},
    )
    finetune_steps: int = field(
        default=1500, metadata={"help": "SVI steps of a fine-tuning", "range": (1, MAX_STEPS)}
    )
    lr: float = field(
        default=FitConfig.lr, metadata={"help": "learning rate from scratch", "range": (0.0, 10.0)}
    )
    finetune_lr: float = field(
        default=FINETUNE_LR,
        metadata={"help": "learning rate of a fine-tuning", "range": (0.0, 10.0)},
    )
    fit_trials: int = field(
        default=30,
        metadata={"help": "search trials a group of simulator settings", "range": (1, 1000)},
    )
    fit_scenarios: int = field(
        default=120,
        metadata={"help": "scenarios simulated a search trial", "range": (10, MAX_SCENARIOS)},
    )
    real_sizes: tuple = field(
        default=(),
        metadata={"help": "real training scenarios of the learning curve: at each size a nested "
                          "subset of the training split (drawn with --seed) trains the real-only "
                          "runs, the fine-tunings of every pretraining and the BLR floor"},
    )  # fmt: skip
    pool_with: tuple = field(
        default=(),
        metadata={"help": "other real sites (paths): a 'pooled' variant trains on the union of "
                          "every site's training split, scored on this site's test split"},
    )  # fmt: skip
    workers: int = field(
        default=1, metadata={"help": "processes training side by side", "range": (1, 1024)}
    )

    def __post_init__(self):
        super().__post_init__()
        missing = [p for p in self.pool_with if not Path(p).exists()]
        if missing:
            raise ValueError(f"pool_with: no such file or folder {missing}")
        if not self.data:
            raise ValueError("data: the transfer job needs a real site (--data PATH)")
        if self.tuned:
            raise ValueError("tuned: the transfer job trains every model with its defaults")
        if not self.seeds or not self.models:
            raise ValueError("seeds and models: at least one each")
        if any(n < 3 for n in (*self.pretrain_sizes, *self.real_sizes)):
            raise ValueError(f"pretrain_sizes and real_sizes: at least 3 each, got "
                             f"{list(self.pretrain_sizes)}, {list(self.real_sizes)}")  # fmt: skip


def _site(path, cache: Path, seed: int) -> ScenarioSet:
    """A real site with its split, read from ``path`` once and kept in ``cache`` (so that
    workers and reruns do not read the source files again)."""
    if not cache.exists():
        load_data(path, 0, seed).save(cache)
    return ScenarioSet.load(cache)


def _real(cfg: TransferConfig, out: Path) -> ScenarioSet:
    """The site of the job (``out/data/real``)."""
    return _site(cfg.data, out / "data" / "real", cfg.seed)


def _sim_fit(cfg: TransferConfig, out: Path, real: ScenarioSet, progress: bool) -> dict:
    """The simulator fitted to the site's training split (``out/sim_fit.json``, made once for
    the same search settings)."""
    path = out / "sim_fit.json"
    want = {"trials": cfg.fit_trials, "scenarios": cfg.fit_scenarios, "seed": cfg.seed}
    if path.exists():
        doc = json.loads(path.read_text())
        if doc.get("search") == want:
            return doc
    fit = fit_simulator(real, cfg.fit_trials, cfg.fit_scenarios, cfg.seed, progress)
    doc = {"search": want, **jsonable(fit.to_dict()), "table": fit.table()}
    write_json(path, doc)
    return doc


def _simulated(cfg: TransferConfig, out: Path, n: int, workers: int = 1,
               progress: bool = False) -> Path:  # fmt: skip
    """The folder of ``n`` scenarios of the fitted simulator (its settings in ``sim_fit.json``),
    made once (:func:`~arnp_pyro.experiments.sim2real.simulated_set`: drawn with ``seed + 1``,
    split with ``seed``; ego-only where the site has no neighbours)."""
    cache = out / "data" / f"sim-like-n{n}-s{cfg.seed}"
    if not cache.exists():
        config = json.loads((out / "sim_fit.json").read_text())["config"]
        rest = {k: v for k, v in config.items() if k not in ("n_scenarios", "seed", "regime")}
        ego_only = not _real(cfg, out).has_neighbours
        simulated_set(cache, n, cfg.seed, config["regime"], ego_only, progress, workers, **rest)
    return cache


def _pooled(cfg: TransferConfig, out: Path, real: ScenarioSet) -> ScenarioSet:
    """The site and every ``pool_with`` site in one set (each read once, kept in
    ``out/data/pool-I``), each scenario marked with whether its source observed the vehicles
    around the ego (``neighbours_observed``, read by ``unobserved_neighbours="unknown"``)."""
    sets = [real, *(_site(p, out / "data" / f"pool-{i}", cfg.seed)
                    for i, p in enumerate(cfg.pool_with))]  # fmt: skip
    marked = []
    for i, s in enumerate(sets):  # the other sites' ids prefixed, so that no two collide
        name = (lambda v, i=i: v) if i == 0 else (lambda v, i=i: f"pool{i}-{v}")
        sc = s.scenarios.assign(neighbours_observed=bool(s.has_neighbours),
                                scenario_id=s.scenarios["scenario_id"].map(name))  # fmt: skip
        tr = s.tracks.assign(scenario_id=s.tracks["scenario_id"].map(name))
        marked.append(ScenarioSet(tr, sc, dict(s.meta), s.source))
    return ScenarioSet.concat(marked)


#: the pooled variant's task: slots of a source without neighbours "unknown", not empty
POOLED_TASK = {"unobserved_neighbours": "unknown"}


def _tasks(cfg: TransferConfig, out: Path, which: str):
    """(train, val, test) task sets of the site (``real``; ``real@N``: N of its training
    scenarios, :func:`~.common.nested_train_order`), of a simulated set (``simN``: no
    test split) or of the pooled sites (``pooled``: its test split this site's alone), made
    once per process."""

    def make():
        real = _real(cfg, out)
        protocol = "causal" if real.has_neighbours else "causal-ego"
        task = with_task_seconds(cfg, real)
        if which == "real":
            return task_sets(real, task, protocol)
        if which.startswith("real@"):  # the first n of the nested order; val whole, and the
            n = int(which[5:])  # test tasks those of the whole split (the same, not built again)
            keep = [
                *nested_train_order(real, cfg.seed)[:n],
                *real.scenarios.loc[real.scenarios["split"] == "val", "scenario_id"],
            ]
            tr, va = task_sets(real.subset(keep), task, protocol, ("train", "val"))
            return tr, va, _tasks(cfg, out, "real")[2]
        if which == "pooled":
            pool = _pooled(cfg, out, real)
            tr, va = task_sets(pool, task, protocol, ("train", "val"), POOLED_TASK)
            return tr, va, task_sets(real, task, protocol, ("test",), POOLED_TASK)[0]
        # read a part at a time: 10 000 simulated scenarios are not held whole in each worker
        sim = ScenarioFolder(_simulated(cfg, out, int(which[3:])))
        return (*task_sets(sim, task, protocol, ("train", "val")), None)

    return per_process(("transfer", str(out), which, cfg.seed), make)


def _run_dir(out: Path, seed: int, model: str, variant: str) -> Path:
    return out / "runs" / f"s{seed}" / model / variant


def real_size(variant: str) -> int | None:
    """The real training scenarios of a curve variant (``real@100``, ``sim1000+ft@100``: 100);
    None for a variant trained on the whole split."""
    return int(variant.rsplit("@", 1)[1]) if "@" in variant else None


def _real_data(variant: str) -> str:
    """The real data a variant trains (or fine-tunes) on: ``real`` or ``real@N``."""
    n = real_size(variant)
    return "real" if n is None else f"real@{n}"


def train_job(cfg: TransferConfig, out: Path, seed: int, model: str, variant: str,
              threads: int) -> dict:  # fmt: skip
    """One training of the job (in this process or a worker): ``real``, ``simN`` (from scratch)
    or ``simN+ft`` (from the ``simN`` run's best checkpoint), each ``@N`` on N real training
    scenarios; reused where finished."""
    torch.set_num_threads(threads)
    run = _run_dir(out, seed, model, variant)
    tr, va, _ = _tasks(cfg, out, _real_data(variant))
    if "+ft" in variant:
        start = variant.split("+ft")[0]
        base, _, _ = load_run(_run_dir(out, seed, model, start), device=cfg.device)
        fcfg = fit_config_for(cfg.finetune_steps, seed, logs_per_validation=2,
                              batch_size=cfg.batch_size, lr=cfg.finetune_lr)  # fmt: skip
        # a copy keeps the pretrained weights and the simulator's normaliser
        fit_or_reuse(copy.deepcopy(base), tr, va, fcfg, run,
                     run_info={"init_from": str(run.parent / start)})  # fmt: skip
        return {"variant": variant, "run": str(run)}
    if variant != _real_data(variant):
        tr, va, _ = _tasks(cfg, out, variant)
    fcfg = job_fit_config(cfg.steps, cfg.batch_size, cfg.lr, seed)
    train_or_reuse(model, run, tr, va, fcfg, seed=seed, device=cfg.device)
    return {"variant": variant, "run": str(run)}


def concat_forecasts(parts: list[Forecasts]) -> Forecasts:
    """Forecasts of several runs on the same tasks, one after the other (the seeds pooled:
    a scenario keeps its id, so resampling it takes every seed's forecasts of it)."""
    cat = lambda name, dim: torch.cat([getattr(p, name) for p in parts], dim)  # noqa: E731
    join = lambda name: [v for p in parts for v in getattr(p, name)]  # noqa: E731
    return Forecasts(
        cat("loc", 1), cat("scale", 1), cat("samples", 1), cat("y", 0), cat("mask", 0),
        cat("lead", 0), join("scenario"),
        None if parts[0].t0 is None else cat("t0", 0), join("phase"), join("kind"),
    )  # fmt: skip


def _paired(fa: Forecasts, fb: Forecasts, seed: int) -> dict:
    """{group: RMSE_a - RMSE_b at :data:`HORIZON` with its interval over scenarios}."""
    out = {}
    for g in GROUPS:
        a, b = forecast_group(fa, g), forecast_group(fb, g)
        if a is not None and b is not None:
            out[g] = paired_bootstrap(a, b, HORIZON, seed=seed)
    return out


def _variants(cfg: TransferConfig) -> list[str]:
    """Every variant of every learned model: on the whole real split, then the curve's."""
    sims = [f"sim{n}" for n in cfg.pretrain_sizes]
    fts = [f"{s}+ft" for s in sims]
    curve = [f"{v}@{n}" for n in cfg.real_sizes for v in ("real", *fts)]
    return ["real", *(["pooled"] if cfg.pool_with else []), *sims, *fts, *curve]


def paired_refs(key: str) -> list[str]:
    """What a result (``model:variant``, or a floor) is paired against: BLR and CV, the model's
    real-only run (None for a floor), each on the variant's real training set (``@N`` where a
    curve's), and, for a variant of another registered model (``arnp-blr`` of ``arnp``), that
    model's same variant (None otherwise)."""
    from arnp_pyro.models import REGISTRY

    model, _, variant = key.partition(":")
    n = real_size(variant or model)
    at = "" if n is None else f"@{n}"
    base = REGISTRY[model].variant_of if variant and model in REGISTRY else None
    return [f"blr{at}", "cv", f"{model}:real{at}" if variant else None,
            f"{base}:{variant}" if base else None]  # fmt: skip


def _forecasts(cfg: TransferConfig, out: Path, seed: int, model: str, variant: str):
    _, _, te = _tasks(cfg, out, "pooled" if variant == "pooled" else "real")
    if variant.startswith("floor"):  # "floor" or "floor@N": fitted on the variant's real data
        data = _real_data(variant)
        tr, va, _ = _tasks(cfg, out, data)
        fcfg = job_fit_config(cfg.steps, cfg.batch_size, cfg.lr, seed)
        m, _ = train_or_reuse(model, _run_dir(out, seed, model, data), tr, va, fcfg,
                              seed=seed, device=cfg.device)  # fmt: skip
    else:
        m, _, _ = load_run(_run_dir(out, seed, model, variant), device=cfg.device)
    return collect(m, te, cfg.num_samples, seed)


def _claim(out: Path, cfg: TransferConfig) -> None:
    """``out`` holds the transfer of one site (its data and seed, in ``out/site.json``): another
    site's run there is refused before any work, since the data, the fit and the runs it keeps
    are that site's (a rerun may add variants: more seeds, sizes or pooled sites)."""
    want = {"data": str(cfg.data), "seed": cfg.seed}
    path = out / "site.json"
    if path.exists():
        have = json.loads(path.read_text())
        if {k: have.get(k) for k in want} != want:
            raise ValueError(f"{out}: holds the transfer of {have} (another --out for {want})")
        return
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, want)


def transfer(cfg: TransferConfig, out_dir="transfer_out", progress: bool = True) -> dict:
    """Run the job (see the module's docstring); returns the dict written to
    ``transfer.json`` (and ``transfer.md``)."""
    out = Path(out_dir)
    _claim(out, cfg)
    t_all = time.time()
    real = _real(cfg, out)
    n_train = int((real.scenarios["split"] == "train").sum())
    big = [n for n in cfg.real_sizes if n > n_train]
    if big:
        raise ValueError(f"real_sizes: {big[0]} is more than the {n_train} training scenarios "
                         f"of {cfg.data}")  # fmt: skip
    sim_fit = _sim_fit(cfg, out, real, progress)
    for n in cfg.pretrain_sizes:  # each simulated set made here, once, before a worker reads it
        _simulated(cfg, out, n, cfg.workers, progress)
    threads = cfg.threads or worker_threads(cfg.workers)
    stages = ([v for v in _variants(cfg) if "+ft" not in v],  # a fine-tuning after its start
              [v for v in _variants(cfg) if "+ft" in v])  # fmt: skip
    for stage in stages:
        jobs = [(cfg, out, s, m, v, threads) for s in cfg.seeds for m in cfg.models for v in stage]
        run_parallel(train_job, jobs, cfg.workers, "transfer", progress)
    pooled = {}
    for m in cfg.models:
        for v in _variants(cfg):
            pooled[f"{m}:{v}"] = concat_forecasts([_forecasts(cfg, out, s, m, v)
                                                   for s in cfg.seeds])  # fmt: skip
    for fl in cfg.floors:
        pooled[fl] = concat_forecasts([_forecasts(cfg, out, s, fl, "floor") for s in cfg.seeds])
    for n in cfg.real_sizes:  # the curve's floor: BLR on the same real scenarios
        if "blr" in cfg.floors:
            pooled[f"blr@{n}"] = concat_forecasts([_forecasts(cfg, out, s, "blr", f"floor@{n}")
                                                   for s in cfg.seeds])  # fmt: skip
    results = {k: manoeuvre_scores(f, HORIZON, cfg.seed) for k, f in pooled.items()}
    paired = {
        k: {ref: _paired(f, pooled[ref], cfg.seed) for ref in paired_refs(k)
            if ref in pooled and ref != k}
        for k, f in pooled.items() if ":" in k
    }  # fmt: skip
    doc = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": jsonable(asdict(replace(cfg, history_s=with_task_seconds(cfg, real).history_s))),
        "site": {
            "data": cfg.data,
            "scenarios": real.scenarios["split"].value_counts().to_dict(),
            "test_kinds": real.split("test").kind_counts(),
            "has_neighbours": bool(real.has_neighbours),
        },
        "sim_fit": {k: sim_fit[k] for k in ("read_off", "searched", "ks_before", "ks_after")},
        "horizon_s": HORIZON,
        "results": results,
        "paired": paired,
        "seconds": round(time.time() - t_all, 1),
    }
    write_json(out / "transfer.json", doc)
    (out / "transfer.md").write_text(transfer_report(doc))
    return doc


def curve_table(doc: dict) -> tuple[list, list]:
    """(columns, rows) of the learning curve on real data extended by simulation: per learned
    model and real training-set size (each of ``real_sizes`` and the whole split), the lateral
    RMSE at :data:`HORIZON` on the crossings of the real-only run, of BLR on the same scenarios
    and of each pretraining fine-tuned on them, with its paired difference to the real-only
    run; and the NLL over all forecasts of the real-only and the fine-tuned runs."""
    from arnp_pyro.tables import diff_ci, num

    c, res, paired = doc["config"], doc["results"], doc["paired"]
    sims = [f"sim{n}" for n in c["pretrain_sizes"]]
    sizes = [*sorted(c.get("real_sizes", ())), doc["site"]["scenarios"]["train"]]

    def cell(key, group, name):
        return num((res.get(key, {}).get(group) or {}).get(name), 2)

    rows = []
    for m in c["models"]:
        for n in sizes:
            at = "" if n == sizes[-1] else f"@{n}"
            real, fts = f"{m}:real{at}", [f"{m}:{sim}+ft{at}" for sim in sims]
            row = [m, n, cell(real, "crossing", "lateral_rmse"), cell(f"blr{at}", "crossing",
                   "lateral_rmse")]  # fmt: skip
            for k in fts:
                row += [cell(k, "crossing", "lateral_rmse"),
                        diff_ci(paired.get(k, {}).get(real, {}).get("crossing"))]  # fmt: skip
            row += [cell(k, "all", "nll_lateral") for k in (real, *fts)]
            rows.append(row)
    columns = ["model", "real scenarios", "crossing RMSE: real only", "BLR",
               *(h for sim in sims for h in (f"{sim}+ft", "minus real-only")),
               "all NLL: real only", *(f"all NLL: {sim}+ft" for sim in sims)]  # fmt: skip
    return columns, rows


def transfer_report(doc: dict) -> str:
    """``transfer.md``: per group the scores of every variant, and the paired differences."""
    from arnp_pyro.tables import coverage_ci, diff_ci, markdown_table, num

    c = doc["config"]
    lines = [
        f"# Transfer to `{doc['site']['data']}`",
        "",
        f"Seeds {c['seeds']} pooled; {c['steps']} steps from scratch, {c['finetune_steps']} "
        f"fine-tuning at lr {c['finetune_lr']:g}; {c['history_s']:g} s history, "
        f"{c['horizon_s']:g} s horizon; scores at {doc['horizon_s']:g} s on the test split "
        f"({doc['site']['test_kinds']}); {doc['seconds']} s. Intervals: 95 % over test "
        "scenarios (each with every seed's forecasts).",
        "",
    ]
    for g in GROUPS:
        rows = []
        for k, res in doc["results"].items():
            r = res.get(g)
            if r is None:
                continue
            p = doc["paired"].get(k, {})
            blr, cv, own, base = paired_refs(k)
            rows.append([k, num(r["lateral_rmse"], 2), num(r["nll_lateral"], 2), coverage_ci(r, 90),
                         coverage_ci(r, 50), num(r["width_90"], 2), f"{r['n_forecasts']} / "
                         f"{r['n_scenarios']}", diff_ci(p.get(blr, {}).get(g)),
                         diff_ci(p.get(cv, {}).get(g)),
                         diff_ci(p.get(own, {}).get(g)),
                         diff_ci(p.get(base, {}).get(g))])  # fmt: skip
        head = ("variant", "lateral RMSE (m)", "NLL", "90 % coverage", "50 % coverage",
                "90 % width (m)", "forecasts / scenarios", "minus BLR", "minus CV",
                "minus real-only", "minus the model it varies")  # fmt: skip
        lines += [f"## {g}", "", *markdown_table(head, rows), ""]
    if c.get("real_sizes"):
        lines += ["## the curve: real scenarios, with and without pretraining", "",
                  f"At {doc['horizon_s']:g} s: lateral RMSE (m) on the crossings, lateral NLL "
                  "over all forecasts; the training sets nested, the last row the whole "
                  "split.", ""]  # fmt: skip
        lines += [*markdown_table(*curve_table(doc)), ""]
    return "\n".join(lines)
