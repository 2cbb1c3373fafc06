"""What every job shares: one base of settings, and the public steps the jobs compose.

Every job (``reproduce``, ``study``, ``cross_site``, ``sim2real``) reads its data, builds its task
sets per protocol, trains a model or reuses a finished run, reads a study's ``tuned.json`` and
writes JSON through these functions; no job imports another job's private names.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, fields, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch

from arnp_pyro.data import (
    ScenarioSet,
    SchemaError,
    TaskConfig,
    TaskSet,
    load_or_simulate,
    split_where_missing,
)
from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.data.tasks import PROTOCOLS
from arnp_pyro.inference.checkpoint import (
    completed_run,
    current_fit_fields,
    load_run,
    matches_run,
)
from arnp_pyro.inference.svi import FitConfig, check_ranges, fit, fit_config_for

__all__ = [
    "MAX_STEPS",
    "MAX_SAMPLES",
    "MAX_SCENARIOS",
    "SamplingSettings",
    "THREADS_HELP",
    "JobSettings",
    "PROTOCOLS",
    "all_models",
    "LEARNED_AND_FLOORS",
    "load_data",
    "with_task_seconds",
    "task_sets",
    "read_tuned",
    "job_fit_config",
    "fit_fields",
    "train_or_reuse",
    "fit_or_reuse",
    "score_summary",
    "site_regime",
    "jsonable",
    "write_json",
    "public",
    "worker_threads",
    "call",
    "run_parallel",
    "per_process",
]


def all_models() -> tuple:
    """Every registered model but the variants of another (``variant_of``: ``arnp-blr``), the
    paper's first and the floors last."""
    from arnp_pyro.models import REGISTRY

    names = {n for n, m in REGISTRY.items() if m.variant_of is None}
    order = ["arnp", "anp", "np", "rmin", "lstm", "rkhs", "cv", "ca"]
    return tuple([m for m in order if m in names] + sorted(names - set(order)))


#: the learned models and the floors a study or a cross-site comparison trains by default
LEARNED_AND_FLOORS = ("arnp", "anp", "np", "rmin", "lstm", "rkhs", "blr", "cv")

#: upper bounds of values that cannot be meant (a typo's extra zeros), refused before any work
MAX_STEPS = 10_000_000
MAX_SAMPLES = 100_000
MAX_SCENARIOS = 10_000_000

#: the help of every ``--threads``: the rule of :func:`worker_threads` for one process
THREADS_HELP = "torch threads (default: 2, or the cores where fewer; 1 a worker when --workers > 1)"

_TASK = TaskConfig()


@dataclass
class JobSettings:
    """The settings every job shares; each default is stated here once.

    A job's config inherits these fields (``ReproduceConfig(JobSettings)``), and the CLI makes
    one option of each (``--seed``, ``--history-s``, ...), with these defaults in ``--help``.
    """

    data: str | None = field(
        default=None, metadata={"help": "a data set (folder or file); default: the simulator"}
    )
    seed: int = field(default=0, metadata={"help": "data, split, training and sampling seed"})
    history_s: float | None = field(
        default=None,
        metadata={
            "help": "seconds of history; default 3 s, or 2 s on short scenarios",
            "range": (0.0, math.inf),
        },
    )
    horizon_s: float = field(
        default=_TASK.horizon_s, metadata={"help": "seconds of horizon", "range": (0.0, math.inf)}
    )
    eval_t0_step_s: float = field(
        default=1.0,
        metadata={"help": "seconds between evaluated forecast times t0", "range": (0.0, math.inf)},
    )
    batch_size: int = field(
        default=16, metadata={"help": "tasks per training step", "range": (1, 100_000)}
    )
    num_samples: int = field(
        default=16, metadata={"help": "predictive samples per forecast", "range": (1, MAX_SAMPLES)}
    )
    device: str = field(default="cpu", metadata={"help": "where models train and predict"})
    threads: int | None = field(default=None, metadata={"help": THREADS_HELP, "range": (1, 1024)})
    tuned: str | None = field(
        default=None, metadata={"help": "tuned.json of `arnp study`: each model's settings"}
    )

    def __post_init__(self):
        check_ranges(self)

    @classmethod
    def shared_fields(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(JobSettings))


@dataclass
class SamplingSettings:
    """The settings of ``arnp evaluate`` and ``arnp predict`` beside their paths: which split,
    how many predictive samples, the sampling seed and the device."""

    split: str = field(default="test", metadata={"help": "split to score ('all' for every one)"})
    num_samples: int = field(
        default=JobSettings.num_samples,
        metadata={"help": "predictive samples per forecast", "range": (1, MAX_SAMPLES)},
    )
    seed: int = field(default=0, metadata={"help": "sampling seed"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda, cuda:N or mps"})

    def __post_init__(self):
        check_ranges(self)


def load_data(
    data: str | None,
    n_scenarios: int,
    seed: int,
    cache_dir: Path | None = None,
    regime: str = "i80",
) -> ScenarioSet:
    """``data`` read from disk, or ``n_scenarios`` simulated with ``seed`` in the simulator's
    ``regime`` (cached in ``cache_dir`` when given: evaluation sets are generated once); with a
    train/val/test split by scenario when the set has none."""
    sset = load_or_simulate(data, n_scenarios, seed, regime, cache_dir, progress=True)
    return split_where_missing(sset, seed)


def with_task_seconds(settings, sset: ScenarioSet):
    """``settings`` with ``history_s`` chosen for the data when it was left open: 3 s, or 2 s
    where the median ego track is under 10 s (CommonRoad windows)."""
    if settings.history_s is not None:
        return settings
    ego = sset.tracks[sset.tracks["is_ego"]]
    span = ego.groupby("scenario_id")["t"].agg(lambda t: t.max() - t.min())
    return replace(settings, history_s=2.0 if float(span.median()) < 10.0 else 3.0)


def task_sets(
    sset: ScenarioSet,
    settings,
    protocol: str,
    splits=("train", "val", "test"),
    task_over: dict | None = None,
) -> list[TaskSet]:
    """TaskSets of ``splits`` under ``protocol`` (one of :data:`PROTOCOLS`); ``settings`` gives
    ``history_s``, ``horizon_s`` and ``eval_t0_step_s``, ``task_over`` other TaskConfig fields."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    tc = TaskConfig(
        protocol=protocol,
        history_s=settings.history_s,
        horizon_s=settings.horizon_s,
        eval_t0_step_s=settings.eval_t0_step_s,
        **(task_over or {}),
    )
    return [TaskSet(sset.split(s), tc) for s in splits]


def nested_train_order(sset: ScenarioSet, seed: int) -> list:
    """The training split's scenario ids in an order drawn with ``seed``: the first ``n`` of
    it are a job's training set of ``n`` real scenarios, so the sets of a curve are nested (the
    same sets in every job that draws them with the same seed)."""
    ids = np.array(sset.split("train").scenarios["scenario_id"])
    return list(np.random.default_rng(seed).permutation(ids))


def read_tuned(path) -> dict:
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


def job_fit_config(steps: int, batch_size: int, lr: float, seed: int) -> FitConfig:
    """A job's run: :func:`~arnp_pyro.inference.svi.fit_config_for`, logging twice a validation."""
    return fit_config_for(steps, seed, logs_per_validation=2, batch_size=batch_size, lr=lr)


def fit_fields(fit: dict, steps: int) -> dict:
    """FitConfig keywords of tuned fit settings (saved as data, independent of the steps):
    ``lr_schedule`` ``constant`` or ``decay`` (to 10 % over the run), ``kl_anneal`` the share of
    the steps over which the KL weight rises, and plain FitConfig fields."""
    fit = current_fit_fields(fit)  # a tuned file written before a field was renamed
    out = {k: v for k, v in fit.items() if k not in ("lr_schedule", "kl_anneal")}
    if fit.get("lr_schedule") == "decay":
        out["lr_decay"] = 0.1 ** (1 / max(steps, 1))
    if "kl_anneal" in fit:
        out["kl_anneal_steps"] = int(fit["kl_anneal"] * steps)
    return out


def train_or_reuse(
    name: str,
    run_dir: Path,
    train: TaskSet,
    val: TaskSet,
    fcfg: FitConfig,
    *,
    seed: int,
    device: str = "cpu",
    reuse: bool = True,
    progress: bool = False,
    model_overrides: dict | None = None,
    normalizer=None,
):
    """Model ``name`` trained into ``run_dir``, or loaded from it where a finished run of the
    same settings is there; a run of the same settings cut off by a kill continues from its
    last checkpoint. Returns ``(model at its best validation checkpoint, training info)``.

    ``normalizer``: ``Normalizer.fit(train, seed=fcfg.seed)``, what ``fit`` would compute,
    where the caller has it already (several models on one training set share it)."""
    from arnp_pyro.models import build

    model = build(name, model_overrides or {}, seed=seed).to(device)
    model.normalizer = normalizer
    same = reuse and matches_run(run_dir, fcfg, train.config, model)
    if same and completed_run(run_dir, fcfg, train.config, model):
        model, _, _ = load_run(run_dir, device=device)
        return model, {
            "reused": True,
            "seconds": None,
            "steps": fcfg.steps,
            "steps_per_second": None,
        }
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
        run_info={"seed": seed, "n_train": len(train), "n_val": len(val)},
    )
    model, _, _ = load_run(run_dir, device=device)  # the best validation checkpoint
    return model, {
        "reused": False,
        "seconds": round(time.time() - t, 1),
        "steps": r.step,
        "steps_per_second": round(r.steps_per_second, 2) if model.trainable else None,
        "best_val_nll": r.best_val_nll,
    }


def fit_or_reuse(
    model,
    train,
    val,
    fcfg: FitConfig,
    run_dir: Path,
    progress: bool = False,
    run_info: dict | None = None,
):
    """``model`` trained into ``run_dir`` unless a completed run of the same settings is there
    (a model built, or one to continue from, such as a pretrained run to fine-tune); the run's
    best checkpoint either way, so that a rerun trains nothing."""
    if not completed_run(run_dir, fcfg, train.config, model):
        fit(model, train, val, fcfg, run_dir=run_dir, progress=progress, run_info=run_info)
    return load_run(run_dir)[0]


def score_summary(res: dict) -> dict:
    """The numbers of one evaluation that the study and cross-site tables show, on all
    forecasts and on the crossing ones."""

    def block(b):
        if not b:
            return None
        ph = b["per_horizon"]
        return {
            "lateral_rmse": {h: ph.get(h, {}).get("lateral_rmse") for h in ("1", "2", "3", "4")},
            "coverage_90_3s": ph.get("3", {}).get("coverage_90"),
            "nll": b["trajectory"]["nll_per_point"],
            "n": b["trajectory"].get("n_tasks"),
        }

    return {"all": block(res), "crossing": block(res.get("per_phase", {}).get("crossing"))}


def site_regime(sset: ScenarioSet) -> str:
    """The simulator regime nearest a data set's site (``us101`` or ``i80``)."""
    sites = set(sset.scenarios["site"].astype(str))
    return "us101" if any("101" in x for x in sites) else "i80"


def jsonable(o):
    """``o`` as JSON data: keys as strings (floats as ``%g``), tuples as lists, NaN and inf as
    null."""
    if isinstance(o, dict):
        return {str(k if not isinstance(k, float) else f"{k:g}"): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def write_json(path, doc) -> None:
    """``doc`` written atomically to ``path`` as indented JSON (see :func:`jsonable`)."""
    atomic_write_bytes(path, json.dumps(jsonable(doc), indent=2).encode())


def public(res: dict) -> dict:
    """``res`` without its private (``_``) entries, such as the forecasts kept for figures."""
    return {k: v for k, v in res.items() if not k.startswith("_")}


def worker_threads(workers: int) -> int:  # THREADS_HELP says this rule
    """Torch threads of each job's process: one where ``workers`` processes share the cores,
    else this process's (at most 2)."""
    return 1 if workers > 1 else max(1, min(torch.get_num_threads(), 2))


def _exit_with_parent(parent: int, every_s: float = 2.0) -> None:
    """Worker initializer: end this process when the job's main process is gone (killed), so
    that no orphan goes on training and writing into the job's folder after it."""

    def watch():
        while True:
            time.sleep(every_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def call(fn, *args):
    """``fn(*args)``: with :func:`run_parallel`, jobs of several kinds in one pool (each job
    ``(fn, *args)``, ``fn`` a module-level function)."""
    return fn(*args)


@contextmanager
def worker_pool(workers: int):
    """``workers`` spawned processes for :func:`run_parallel`, kept for several of its calls
    (a worker's imports and cached task sets serve every job it runs); None for one worker
    (the jobs then run in this process)."""
    if workers == 1:
        yield None
        return
    ctx = get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),)
    ) as ex:
        yield ex


def start_parallel(fn, jobs: list[tuple], pool=None):
    """``fn(*job)`` for every job, started in ``pool`` (a :func:`worker_pool`; None: run in
    this process when waited for); a function ``wait(desc, progress)`` that returns the
    results in the order of the jobs. On the first failure the jobs not yet started are
    cancelled and the error is raised."""
    from tqdm.auto import tqdm

    if pool is None:
        return lambda desc="", progress=False: [
            fn(*j) for j in tqdm(jobs, desc=desc, disable=not progress)
        ]
    futs = [pool.submit(fn, *j) for j in jobs]

    def wait(desc: str = "", progress: bool = False) -> list:
        try:
            for f in tqdm(futs, desc=desc, disable=not progress):
                f.result()
        except BaseException:
            for f in futs:
                f.cancel()
            raise
        return [f.result() for f in futs]

    return wait


def run_parallel(fn, jobs: list[tuple], workers: int, desc: str, progress: bool,
                 pool=None) -> list:  # fmt: skip
    """``fn(*job)`` for every job, in ``workers`` spawned processes (those of ``pool``, a
    :func:`worker_pool`, where given); the results in the order of the jobs. Each job must
    seed itself (its results then do not depend on the worker count) and save what it makes;
    on the first failure the jobs not yet started are cancelled and the error is raised."""
    if workers == 1 or pool is not None:  # one worker: no pool (worker_pool(1) is None)
        return start_parallel(fn, jobs, pool)(desc, progress)
    with worker_pool(workers) as ex:
        return start_parallel(fn, jobs, ex)(desc, progress)


def run_longest_first(fn, jobs: list[tuple], cost, workers: int, desc: str, progress: bool,
                      pool=None) -> list:  # fmt: skip
    """:func:`run_parallel` with the jobs started in decreasing ``cost(job)`` (an estimate of
    its seconds), so that a long job does not start last while the other workers idle; the
    results in the order of ``jobs``."""
    order = sorted(range(len(jobs)), key=lambda i: -cost(jobs[i]))
    done = run_parallel(fn, [jobs[i] for i in order], workers, desc, progress, pool)
    out = [None] * len(jobs)
    for i, r in zip(order, done, strict=True):
        out[i] = r
    return out


_MEMO: OrderedDict = OrderedDict()


def per_process(key, make, keep: int = 4):
    """``make()``, made once per process for ``key`` (a job's data and task sets, which every
    training of the job in this process, or in this worker, shares); the ``keep`` latest keys
    are kept."""
    if key in _MEMO:
        _MEMO.move_to_end(key)
        return _MEMO[key]
    value = make()
    _MEMO[key] = value
    while len(_MEMO) > keep:
        _MEMO.popitem(last=False)
    return value
