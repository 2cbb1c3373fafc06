"""``arnp study``: every learned model tuned with the same effort, trained over seeds, and ARNP's
ablations, on one data set and protocol.

Three stages, each resumable (a killed study continues where it stopped):

1. **Tuning** (Optuna, SQLite storage ``DIR/study.db``; a PostgreSQL URL with ``storage=`` for
   several machines): the same number of completed trials for every learned model over its
   natural knobs (:data:`SEARCH_SPACES`), each trial a training of ``trial_steps`` steps scored by
   its best validation NLL (nats per point). Trials of a killed worker are failed through
   Optuna's heartbeat and do not count. The chosen settings are written as data to
   ``DIR/tuned.json``, which ``arnp reproduce --tuned`` reads.
2. **Seeds**: every model with its tuned settings, trained ``final_steps`` steps for each seed of
   ``seeds`` and evaluated on the test split; the table gives mean and spread (standard deviation
   over seeds) and, per horizon, a paired bootstrap of ARNP against the best other model.
3. **Ablations** of ARNP (:data:`ABLATIONS`): one change at a time to the tuned ARNP, each
   trained with the first seed; one line each with its effect on lateral RMSE at 3 s / 4 s, NLL
   and coverage, against the tuned ARNP of the same seed; :data:`PREDICT_ABLATIONS` change only
   how that ARNP predicts (z at its mean), with nothing retrained.
4. **Intent** (:mod:`.intent`): for every model's first seed, the predictive mass on the true
   outcome (left, keep, right) 3 s ahead of forecasts made at t0 = -2 s, and the figure
   ``DIR/intent.png``.

``workers`` processes share the storage and the run folders (trainings run in
``DIR/runs/...`` and reuse completed runs: see :func:`arnp_pyro.experiments.common.train_or_reuse`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from arnp_pyro.data import ScenarioSet
from arnp_pyro.inference.compare import paired_bootstrap
from arnp_pyro.inference.evaluate import collect, scores
from arnp_pyro.inference.intent import intent_lines
from arnp_pyro.inference.svi import FitConfig, fit_config_for
from arnp_pyro.tables import markdown_table, mean_sd, num, paired_table

from .common import (
    LEARNED_AND_FLOORS,
    MAX_SCENARIOS,
    MAX_STEPS,
    PROTOCOLS,
    JobSettings,
    fit_fields,
    jsonable,
    load_data,
    run_parallel,
    score_summary,
    task_sets,
    train_or_reuse,
    with_task_seconds,
    worker_threads,
    write_json,
)

__all__ = [
    "StudyConfig",
    "SEARCH_SPACES",
    "ABLATIONS",
    "PREDICT_ABLATIONS",
    "study",
    "tune_model",
    "write_study_report",
]

LATENT = ("arnp", "anp", "np")


def _width(trial, default: tuple) -> tuple:
    w = trial.suggest_categorical("width", [64, 128, 256])
    return tuple(w for _ in default)


def _np_family(name: str):
    def space(trial, steps: int) -> tuple[dict, dict]:
        from arnp_pyro.models import REGISTRY

        d = REGISTRY[name].config_cls()
        model = {
            "hidden": _width(trial, d.hidden),
            "decoder_hidden": _width(trial, d.decoder_hidden),
        }
        fit = {
            "lr": trial.suggest_float("lr", 1e-4, 3e-3, log=True),
            "lr_schedule": trial.suggest_categorical("lr_schedule", ["constant", "decay"]),
        }
        if name in LATENT:
            fit["kl_anneal"] = trial.suggest_categorical("kl_anneal", [0.0, 0.25])
            fit["num_particles"] = trial.suggest_categorical("num_particles", [1, 2])
        return model, fit

    return space


def _lstm(trial, steps: int) -> tuple[dict, dict]:
    model = {
        "hidden": trial.suggest_categorical("hidden", [32, 64, 128]),
        "dropout": trial.suggest_categorical("dropout", [0.0, 0.1, 0.2, 0.3]),
    }
    fit = {
        "lr": trial.suggest_float("lr", 1e-4, 3e-3, log=True),
        "lr_schedule": trial.suggest_categorical("lr_schedule", ["constant", "decay"]),
    }
    return model, fit


def _rkhs(trial, steps: int) -> tuple[dict, dict]:
    # lengthscale and ridge are chosen inside the fit on validation, over their grids; the cap on
    # its training tasks bounds time and is not tuned (a smaller one only handicaps it)
    return {"history_s": trial.suggest_categorical("history_s", [0.5, 1.0, 2.0])}, {}


def _blr(trial, steps: int) -> tuple[dict, dict]:
    return {
        "history_s": trial.suggest_categorical("history_s", [1.0, 2.0, 3.0]),
        "every_s": trial.suggest_categorical("every_s", [0.25, 0.5, 1.0]),
    }, {}


#: model name -> ``space(trial, steps) -> (model config overrides, fit settings)``
SEARCH_SPACES = {
    "arnp": _np_family("arnp"),
    "anp": _np_family("anp"),
    "np": _np_family("np"),
    "rmin": _np_family("rmin"),
    "lstm": _lstm,
    "rkhs": _rkhs,
    "blr": _blr,
}

#: ARNP ablations: name -> (model overrides, fit overrides, task overrides), on the tuned ARNP.
#: Results are kept under their position (``ablations/NN``): add new ones at the end.
ABLATIONS = {
    "mean function zero (not CV)": ({"mean_function": "zero"}, {}, {}),
    "no recurrent encoder (ANP)": ({"recurrent": False}, {}, {}),
    "mean aggregation (no attention)": ({"deterministic": "uniform"}, {}, {}),
    "no latent path": ({"latent": False}, {}, {}),
    "analytic KL (meanfield)": ({}, {"objective": "meanfield", "num_particles": 1}, {}),
    "4 particles": ({}, {"num_particles": 4}, {}),
    "MSE loss (unit variance)": ({"likelihood": "mse"}, {}, {}),
    "window L = 5": ({}, {}, {"window": 5}),
    "window L = 20": ({}, {}, {"window": 20}),
    "beta-NLL loss (beta = 0.5)": ({"likelihood": "beta-nll"}, {}, {}),
    "eq. 5 ELBO (Trace_ELBO, one particle)": ({}, {"objective": "trace", "num_particles": 1}, {}),
}

#: ablations of prediction alone, on the tuned ARNP of the first seed (nothing retrained):
#: name -> keyword arguments of :func:`arnp_pyro.inference.evaluate.collect`
PREDICT_ABLATIONS = {
    "z at its mean when predicting": {"latent_at_mean": True},
}


@dataclass
class StudyConfig(JobSettings):
    """Settings of ``arnp study``: the shared ones (:class:`JobSettings`) and the study's own;
    ``budget`` scales the trials and the training steps."""

    n_scenarios: int = field(
        default=300, metadata={"help": "simulated scenarios", "range": (3, MAX_SCENARIOS)}
    )
    protocol: str = field(default="causal", metadata={"help": f"of {', '.join(PROTOCOLS)}"})
    models: tuple = field(default=LEARNED_AND_FLOORS, metadata={"help": "registry names"})
    trials: int = field(
        default=6, metadata={"help": "completed trials per learned model", "range": (1, 100_000)}
    )
    trial_steps: int = field(
        default=400, metadata={"help": "SVI steps of a tuning trial", "range": (1, MAX_STEPS)}
    )
    final_steps: int = field(
        default=1200, metadata={"help": "SVI steps of a final training", "range": (1, MAX_STEPS)}
    )
    seeds: tuple = field(default=(0, 1, 2), metadata={"help": "training seeds"})
    ablations: tuple = field(default_factory=lambda: tuple(ABLATIONS))
    budget: float = field(
        default=1.0, metadata={"help": "scales trials and steps", "range": (0.0, math.inf)}
    )
    workers: int = field(
        default=1, metadata={"help": "processes sharing the study", "range": (1, 1024)}
    )
    storage: str | None = field(
        default=None, metadata={"help": "Optuna storage URL (default sqlite:///OUT/study.db)"}
    )
    # Optuna heartbeat of running trials (s); a trial silent for 3 beats is failed (a dead worker)
    heartbeat_s: int = field(
        default=30, metadata={"help": "seconds between heartbeats of a trial", "range": (1, 86_400)}
    )

    def __post_init__(self):
        super().__post_init__()
        unknown = set(self.ablations) - set(ABLATIONS)
        if unknown:
            raise ValueError(f"unknown ablations {sorted(unknown)}; known: {list(ABLATIONS)}")

    def resolved(self) -> StudyConfig:
        b = self.budget
        return replace(
            self,
            trials=max(1, int(round(self.trials * b))),
            trial_steps=max(10, int(round(self.trial_steps * b))),
            final_steps=max(10, int(round(self.final_steps * b))),
            budget=1.0,
        )


# --------------------------------------------------------------------------- data and tasks


def _data(cfg: StudyConfig, out: Path) -> ScenarioSet:
    """The study's data: read, or simulated once and cached in ``DIR/data`` (as reproduce)."""
    return load_data(cfg.data, cfg.n_scenarios, cfg.seed, out / "data")


def _tasks(cfg: StudyConfig, sset: ScenarioSet, task_over: dict | None = None):
    """Train, val and test TaskSets, as reproduce builds them (``cfg.history_s`` resolved by
    :func:`study`)."""
    return task_sets(sset, cfg, cfg.protocol, task_over=task_over)


def _fit_config(cfg: StudyConfig, steps: int, seed: int, over: dict | None = None) -> FitConfig:
    base = fit_config_for(steps, seed, validations=4, batch_size=cfg.batch_size)
    return replace(base, **fit_fields(over or {}, steps))


# --------------------------------------------------------------------------- stage 1: tuning


def _storage(cfg: StudyConfig, out: Path):
    import optuna

    url = cfg.storage or f"sqlite:///{(out / 'study.db').resolve()}"
    return optuna.storages.RDBStorage(
        url, heartbeat_interval=cfg.heartbeat_s, grace_period=3 * cfg.heartbeat_s
    )


def _fail_unstarted(st, grace_s: float) -> None:
    """Fail the RUNNING trials of ``st`` that a killed worker created but never began: Optuna's
    own stale-trial check skips a trial that has not yet written a heartbeat, so a kill between
    ``ask`` and the first heartbeat would leave it RUNNING for ever. A live trial has begun
    (:func:`tune_model`'s objective records a heartbeat, then the ``begun`` mark, before any
    work), so a trial without the mark and older than the grace period is dead."""
    import datetime

    from optuna.trial import TrialState

    now = datetime.datetime.now()
    for t in st.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        old = t.datetime_start is not None and (now - t.datetime_start).total_seconds() > grace_s
        if old and not t.user_attrs.get("begun"):
            st.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)


def _complete(study) -> list:
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def tune_model(name: str, cfg: StudyConfig, out: Path, threads: int = 1) -> dict:
    """Run trials of ``name`` until the study holds ``cfg.trials`` completed ones."""
    import optuna
    from optuna.study import MaxTrialsCallback
    from optuna.trial import TrialState

    from arnp_pyro.inference.svi import fit
    from arnp_pyro.models import build

    torch.set_num_threads(threads)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sset = _data(cfg, out)
    train, val, _ = _tasks(cfg, sset)
    sampler = optuna.samplers.TPESampler(
        seed=cfg.seed + sorted(SEARCH_SPACES).index(name),
        n_startup_trials=max(1, min(4, cfg.trials // 2)),
    )
    st = optuna.create_study(
        study_name=f"{cfg.protocol}-{name}",
        storage=_storage(cfg, out),
        sampler=sampler,
        direction="minimize",
        load_if_exists=True,
    )
    st.set_user_attr("trial_steps", cfg.trial_steps)
    _fail_unstarted(st, 3 * cfg.heartbeat_s)

    def objective(trial):
        # a heartbeat now, then the mark: a RUNNING trial without the mark never began
        st._storage.record_heartbeat(trial._trial_id)
        trial.set_user_attr("begun", True)
        model_over, fit_over = SEARCH_SPACES[name](trial, cfg.trial_steps)
        trial.set_user_attr("model", model_over)
        trial.set_user_attr("fit", fit_over)
        model = build(name, model_over, seed=cfg.seed)
        r = fit(
            model, train, val, _fit_config(cfg, cfg.trial_steps, cfg.seed, fit_over), progress=False
        )
        if r.best_val_nll is None or not math.isfinite(r.best_val_nll):
            raise optuna.TrialPruned("no finite validation NLL")
        return float(r.best_val_nll)

    left = cfg.trials - len(_complete(st))
    if left > 0:
        st.optimize(
            objective,
            n_trials=left + 2 * cfg.trials,  # room for failed trials; the callback stops it
            callbacks=[MaxTrialsCallback(cfg.trials, states=(TrialState.COMPLETE,))],
            catch=(RuntimeError, ValueError),
        )
    return _best(st, cfg.trials)


def _best(st, trials: int) -> dict:
    """The best of the first ``trials`` completed trials (by trial number): workers that finish
    together can complete one or two more than asked, and those do not count, so that every
    model is chosen from the same number of trials."""
    done = sorted(_complete(st), key=lambda t: t.number)[:trials]
    if not done:
        return {"trials": 0}
    b = min(done, key=lambda t: t.value)
    return {
        "trials": len(done),
        "best_val_nll": b.value,
        "params": b.params,
        "model": b.user_attrs.get("model", {}),
        "fit": b.user_attrs.get("fit", {}),
    }


def tune(cfg: StudyConfig, out: Path, progress: bool = True) -> dict:
    """Stage 1: every learned model tuned with ``cfg.trials`` trials; writes ``tuned.json``."""
    names = [m for m in cfg.models if m in SEARCH_SPACES]
    threads = worker_threads(cfg.workers)
    # with several workers each model's study gets one process per worker; they share its
    # storage, and Optuna's MaxTrialsCallback stops them at cfg.trials completed trials
    jobs = [(n, cfg, out, threads) for n in names for _ in range(cfg.workers)]
    run_parallel(tune_model, jobs, cfg.workers, "tuning", progress)
    import optuna

    tuned = {}
    for n in names:
        st = optuna.load_study(study_name=f"{cfg.protocol}-{n}", storage=_storage(cfg, out))
        tuned[n] = _best(st, cfg.trials)
    doc = {
        "protocol": cfg.protocol,
        "trials_per_model": cfg.trials,
        "trial_steps": cfg.trial_steps,
        "selected_on": "best validation NLL (nats per point)",
        "models": tuned,
    }
    write_json(out / "tuned.json", doc)
    return doc


# --------------------------------------------------------------------------- stages 2 and 3


def train_and_score(job: dict, cfg: StudyConfig, out: Path, threads: int = 1) -> dict:
    """One training (resumable in its run folder) and its test scores, saved as JSON."""
    torch.set_num_threads(threads)
    res_file = out / "results" / f"{job['key']}.json"
    if res_file.exists():
        return json.loads(res_file.read_text())
    sset = _data(cfg, out)
    train, val, test = _tasks(cfg, sset, job.get("task"))
    fcfg = _fit_config(cfg, cfg.final_steps, job["seed"], job.get("fit"))
    model, info = train_or_reuse(
        job["model"],
        out / "runs" / job["key"],
        train,
        val,
        fcfg,
        seed=job["seed"],
        model_overrides=job.get("overrides"),
    )
    res = scores(collect(model, test, cfg.num_samples, job["seed"]))
    doc = {"job": job, "training": info, "scores": score_summary(jsonable(res))}
    res_file.parent.mkdir(parents=True, exist_ok=True)
    write_json(res_file, doc)
    return doc


def _jobs(cfg: StudyConfig, tuned: dict) -> list[dict]:
    jobs = []
    for m in cfg.models:
        t = tuned["models"].get(m, {})
        for s in cfg.seeds:
            jobs.append(
                {
                    "key": f"seeds/{m}-s{s}",
                    "stage": "seeds",
                    "model": m,
                    "seed": s,
                    "overrides": t.get("model", {}),
                    "fit": t.get("fit", {}),
                }
            )
    if "arnp" in cfg.models:
        t = tuned["models"].get("arnp", {})
        for i, name in enumerate(cfg.ablations):
            mo, fo, to = ABLATIONS[name]
            jobs.append(
                {
                    "key": f"ablations/{i:02d}",
                    "stage": "ablations",
                    "ablation": name,
                    "model": "arnp",
                    "seed": cfg.seeds[0],
                    "overrides": {**t.get("model", {}), **mo},
                    "fit": {**t.get("fit", {}), **fo},
                    "task": to,
                }
            )
    return jobs


def _first_seed_model(cfg: StudyConfig, out: Path, name: str):
    """The trained model of the seeds stage for ``name`` and the first seed."""
    from arnp_pyro.inference.checkpoint import load_run

    return load_run(out / "runs" / "seeds" / f"{name}-s{cfg.seeds[0]}")[0]


def predict_ablations(cfg: StudyConfig, out: Path, test) -> list[dict]:
    """:data:`PREDICT_ABLATIONS` on the first seed's tuned ARNP (cached in ``results/``)."""

    res = []
    for i, (name, kw) in enumerate(PREDICT_ABLATIONS.items()):
        f = out / "results" / "ablations" / f"predict-{i:02d}.json"
        if f.exists():
            res.append(json.loads(f.read_text()))
            continue
        model = _first_seed_model(cfg, out, "arnp")
        sc = scores(collect(model, test, cfg.num_samples, cfg.seeds[0], **kw))
        doc = {
            "ablation": name,
            "predict": kw,
            "scores": score_summary(jsonable(sc)),
            "training": None,
        }
        f.parent.mkdir(parents=True, exist_ok=True)
        write_json(f, doc)
        res.append(doc)
    return res


def intent(cfg: StudyConfig, out: Path, test, models) -> dict:
    """Intent at t0 = -2 s (:mod:`.intent`) for the first seed of every model, and its figure
    ``DIR/intent.png`` (predictive samples 3 s ahead by true outcome)."""
    from arnp_pyro.inference.intent import INTENT_T0, intent_summary, pairs_at_t0, plot_intent_of

    pairs = pairs_at_t0(test, INTENT_T0)
    if not pairs:
        return {}
    fc = {
        m: collect(_first_seed_model(cfg, out, m), test, cfg.num_samples, cfg.seeds[0], pairs=pairs)
        for m in models
    }
    plot_intent_of(
        fc,
        out / "intent.png",
        f"predictive samples 3 s ahead from t0 = {INTENT_T0:g} s, by the true outcome "
        f"(protocol {cfg.protocol}, first seed)",
        seed=cfg.seeds[0],
    )
    return {m: intent_summary(f) for m, f in fc.items()}


def _paired(cfg: StudyConfig, out: Path, seeds_tab: dict, test) -> dict:
    """ARNP against the best other model per horizon (first seed), paired over test scenarios."""
    if "arnp" not in seeds_tab or len(seeds_tab) < 2:
        return {}
    s0 = cfg.seeds[0]
    fc = {}
    res = {}
    for h in ("3", "4"):
        rm = {
            m: v["crossing"]["lateral_rmse"][h]["mean"]
            for m, v in seeds_tab.items()
            if m != "arnp" and v.get("crossing") and v["crossing"]["lateral_rmse"][h]["mean"]
        }
        if not rm:
            continue
        best = min(rm, key=rm.get)
        for m in ("arnp", best):
            if m not in fc:
                fc[m] = collect(_first_seed_model(cfg, out, m), test, cfg.num_samples, s0)
        idx = [i for i, p in enumerate(fc["arnp"].phase or []) if p == "crossing"]
        r = paired_bootstrap(fc["arnp"].select(idx), fc[best].select(idx), float(h), seed=s0)
        if r is not None:
            res[h] = {"against": best, **r}
    return res


def _mean_sd(vals) -> dict:
    v = np.array([x for x in vals if x is not None], float)
    if not len(v):
        return {"mean": None, "sd": None}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0}


def _seed_table(results: list[dict]) -> dict:
    """Per model: mean and standard deviation over seeds of every number of
    :func:`~arnp_pyro.experiments.common.score_summary`."""
    by = {}
    for r in results:
        if r["job"]["stage"] == "seeds":
            by.setdefault(r["job"]["model"], []).append(r["scores"])
    tab = {}
    for m, runs in by.items():
        tab[m] = {"seeds": len(runs)}
        for g in ("all", "crossing"):
            blocks = [x[g] for x in runs if x[g]]
            if not blocks:
                tab[m][g] = None
                continue

            tab[m][g] = {
                "lateral_rmse": {
                    h: _mean_sd([b["lateral_rmse"][h] for b in blocks]) for h in "1234"
                },
                "nll": _mean_sd([b["nll"] for b in blocks]),
                "coverage_90_3s": _mean_sd([b["coverage_90_3s"] for b in blocks]),
                "n": blocks[0]["n"],
            }
    return tab


def study(cfg: StudyConfig | None = None, out_dir="study_out", progress: bool = True) -> dict:
    """The three stages; returns the dict also written to ``DIR/study.json``."""
    cfg = (cfg or StudyConfig()).resolved()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    sset = _data(cfg, out)  # generated once, cached for the workers
    cfg = with_task_seconds(cfg, sset)
    tuned = tune(cfg, out, progress)
    threads = worker_threads(cfg.workers)
    jobs = _jobs(cfg, tuned)
    results = run_parallel(
        train_and_score,
        [(j, cfg, out, threads) for j in jobs],
        cfg.workers,
        "seeds+ablations",
        progress,
    )
    seeds_tab = _seed_table(results)
    base = next(
        (r for r in results if r["job"]["stage"] == "seeds" and r["job"]["model"] == "arnp"
         and r["job"]["seed"] == cfg.seeds[0]),
        None,
    )  # fmt: skip
    ablations = [
        {"ablation": r["job"]["ablation"], "scores": r["scores"], "training": r["training"]}
        for r in results
        if r["job"]["stage"] == "ablations"
    ]
    _, _, test = _tasks(cfg, sset)
    if base is not None:
        ablations += predict_ablations(cfg, out, test)
    doc = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": jsonable(asdict(cfg)),
        "data": {
            "source": cfg.data or f"simulator (i80 regime, {cfg.n_scenarios} scenarios)",
            "scenarios": sset.scenarios["split"].value_counts().to_dict(),
            "kinds": sset.kind_counts(),
        },
        "tuned": tuned,
        "seeds": seeds_tab,
        "paired_bootstrap": _paired(cfg, out, seeds_tab, test),
        "ablation_base": base["scores"] if base else None,
        "ablations": ablations,
        "intent": intent(cfg, out, test, list(seeds_tab)),
    }
    doc["seconds"] = round(time.time() - t0, 1)
    write_json(out / "study.json", doc)
    write_study_report(doc, out / "study.md")
    return doc


# --------------------------------------------------------------------------- report


def _tuning_lines(doc: dict) -> list[str]:
    rows = [
        [
            m,
            t.get("trials", 0),
            num(t.get("best_val_nll"), 3),
            f"`{json.dumps(t.get('params', {}))}`",
        ]
        for m, t in doc["tuned"]["models"].items()
    ]
    return [
        "## Tuning (Optuna TPE, selected on validation NLL)",
        "",
        *markdown_table(("model", "trials", "best val NLL", "chosen settings"), rows),
    ]


def _seeds_lines(doc: dict) -> list[str]:
    rows = []
    for m, t in doc["seeds"].items():
        cr, al = t.get("crossing") or {}, t.get("all") or {}
        rows.append(
            [
                m,
                t["seeds"],
                mean_sd(cr.get("lateral_rmse", {}).get("3")),
                mean_sd(cr.get("lateral_rmse", {}).get("4")),
                mean_sd(al.get("lateral_rmse", {}).get("3")),
                mean_sd(al.get("lateral_rmse", {}).get("4")),
                mean_sd(cr.get("nll")),
                mean_sd(cr.get("coverage_90_3s")),
            ]
        )
    header = (
        "model",
        "seeds",
        "crossing 3 s",
        "crossing 4 s",
        "all 3 s",
        "all 4 s",
        "NLL",
        "cov90 3 s",
    )
    lines = [
        "",
        "## Over seeds: mean ± standard deviation",
        "",
        "Lateral RMSE (m) on the forecasts whose horizon contains the crossing and on all "
        "forecasts; NLL in nats per point (crossing); 90 % coverage at 3 s (crossing).",
        "",
        *markdown_table(header, rows),
    ]
    pb = doc.get("paired_bootstrap") or {}
    if pb:
        lines += ["", "ARNP minus the best other model (by mean over seeds), first seed, crossing "
                  "forecasts, paired bootstrap over test scenarios:", "",
                  *paired_table(pb, "difference (m)")]  # fmt: skip
    return lines


def _ablation_lines(doc: dict) -> list[str]:
    base = (doc.get("ablation_base") or {}).get("crossing")
    if not (doc.get("ablations") and base):
        return []

    def d(v, b, nd=2):
        return "—" if v is None or b is None else f"{v:.{nd}f} ({v - b:+.{nd}f})"

    rows = []
    for a in doc["ablations"]:
        s = a["scores"].get("crossing")
        if s:
            rows.append(
                [
                    a["ablation"],
                    d(s["lateral_rmse"]["3"], base["lateral_rmse"]["3"]),
                    d(s["lateral_rmse"]["4"], base["lateral_rmse"]["4"]),
                    d(s["nll"], base["nll"], 3),
                    d(s["coverage_90_3s"], base["coverage_90_3s"]),
                ]
            )
    return [
        "",
        "## Ablations of the tuned ARNP (first seed, crossing forecasts)",
        "",
        f"Tuned ARNP: lateral RMSE 3 s {num(base['lateral_rmse']['3'], 2)} m, 4 s "
        f"{num(base['lateral_rmse']['4'], 2)} m, NLL {num(base['nll'], 3)}, cov90 "
        f"{num(base['coverage_90_3s'], 2)}. Each line: the value, and its change against it.",
        "",
        *markdown_table(("ablation", "lat RMSE 3 s", "lat RMSE 4 s", "NLL", "cov90 3 s"), rows),
    ]


def write_study_report(doc: dict, path) -> None:
    c = doc["config"]
    lines = [
        "# arnp-pyro: study (tuning, seeds, ablations)",
        "",
        f"Data: {doc['data']['source']}; scenarios {doc['data']['scenarios']}; kinds "
        f"{doc['data']['kinds']}. Protocol `{c['protocol']}`; {c['trials']} completed trials per "
        f"learned model of {c['trial_steps']} steps; final trainings {c['final_steps']} steps; "
        f"seeds {c['seeds']}; {doc['seconds']} s.",
        "",
    ]
    lines += _tuning_lines(doc)
    lines += _seeds_lines(doc)
    lines += _ablation_lines(doc)
    lines += intent_lines(doc.get("intent") or {}, "first seed")
    Path(path).write_text("\n".join(lines) + "\n")
