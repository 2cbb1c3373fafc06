"""Learning curves: each model against the size of its simulated training set (issue 33).

Closed-form regressors win a toy-sized comparison by construction, so the head-to-head has to
be measured where a neural process has data: training sets of ``sizes`` simulated scenarios
(nested: the simulator's scenario ``i`` depends only on its seed and ``i``, so the first 300
of a 1 000-scenario set are the 300-scenario set), one validation set and one test set
simulated apart with their own seeds, the same for every size. Each model is trained to
convergence: a step budget that grows with the data (``steps_per_scenario`` times the size,
between ``min_steps`` and ``max_steps``), a validation every sixth of it (at most every 250
steps), and a stop after ``patience`` validations without improvement (12: 3000 steps at the
larger sizes); the best validation checkpoint is scored.

Every training is resumable and every result is saved as it is made (``OUT/results/*.json``,
and the predictive means of its test forecasts in ``OUT/means/*.pt`` for the paired
comparisons), so the curve grows over several sittings and an interrupted run costs at most
the steps since its last checkpoint; a rerun with more sizes or seeds trains only what is new.
The report (``OUT/learning_curve.md``) and its figure (``OUT/learning_curve.png``) are written
from the results there, whatever has finished.

``workers`` processes train the jobs side by side (one torch thread each); every job seeds
itself, so its result does not depend on the worker count. The jobs go seed by seed (the first
seed's whole curve first), so a sitting cut short still leaves a complete curve of one seed.

    arnp learning-curve --out lc --sizes 300,1000,3000 --seeds 0,1,2 --workers 2

On a data set of its own (``--data``, e.g. MONA): its validation and test splits, and training
sets of ``sizes`` scenarios drawn nested from its training split in an order of ``seed``
(:func:`prepare_real_data`); the data is read once and its splits saved under ``OUT/data``.

    arnp learning-curve --data ../shared/data/mona_commonroad --sizes 100,300,600 --out lc_mona
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from arnp_pyro.data import ScenarioSet, TaskSet, simulate_to
from arnp_pyro.data.files import atomic_torch_save
from arnp_pyro.data.tasks import TaskConfig
from arnp_pyro.inference.compare import paired_bootstrap
from arnp_pyro.inference.evaluate import collect, point_forecasts, scores
from arnp_pyro.inference.svi import FitConfig, fit_config_for
from arnp_pyro.tables import diff_ci, markdown_table, mean_sd, num

from .common import (
    MAX_SCENARIOS,
    MAX_STEPS,
    JobSettings,
    fit_fields,
    jsonable,
    load_data,
    nested_train_order,
    per_process,
    read_tuned,
    run_parallel,
    score_summary,
    train_or_reuse,
    with_task_seconds,
    worker_threads,
    write_json,
)

__all__ = [
    "LearningCurveConfig",
    "steps_for",
    "curve_jobs",
    "curve_job",
    "learning_curve",
    "curve_table",
    "write_curve_report",
]


@dataclass
class LearningCurveConfig(JobSettings):
    """Settings of ``arnp learning-curve``: the shared ones (:class:`JobSettings`) and its own."""

    sizes: tuple = field(
        default=(300, 1000, 3000, 10000),
        metadata={"help": "training scenarios (simulated, or drawn from --data)"},
    )
    seeds: tuple = field(default=(0, 1, 2), metadata={"help": "model seeds (init, batches)"})
    one_seed_above: int = field(
        default=3000,
        metadata={
            "help": "sizes above this train the first seed only",
            "range": (0, MAX_SCENARIOS),
        },
    )
    models: tuple = field(
        default=("arnp", "anp", "rmin", "blr", "rkhs", "cv"), metadata={"help": "registry names"}
    )
    steps_per_scenario: float = field(
        default=5.0,
        metadata={"help": "step budget per training scenario", "range": (0.0, math.inf)},
    )
    min_steps: int = field(
        default=1500, metadata={"help": "smallest step budget", "range": (1, MAX_STEPS)}
    )
    max_steps: int = field(
        default=30000, metadata={"help": "largest step budget", "range": (1, MAX_STEPS)}
    )
    # 4 stopped ARNP at 3000 scenarios after 4250 of 15 000 steps, on a validation NLL that
    # swings by 0.5 nats between validations; given 12, it went on to a better one
    # (docs/log/results-history.md)
    patience: int = field(
        default=12,
        metadata={
            "help": "validations without improvement before a run stops",
            "range": (1, 100_000),
        },
    )
    lr: float = field(
        default=FitConfig.lr, metadata={"help": "learning rate", "range": (0.0, math.inf)}
    )
    n_val: int = field(
        default=300,
        metadata={
            "help": "simulated validation scenarios (without --data)",
            "range": (1, MAX_SCENARIOS),
        },
    )
    n_test: int = field(
        default=600,
        metadata={"help": "simulated test scenarios (without --data)", "range": (1, MAX_SCENARIOS)},
    )
    protocol: str = field(default="causal", metadata={"help": "causal or causal-ego"})
    workers: int = field(
        default=1, metadata={"help": "processes training side by side", "range": (1, 1024)}
    )

    def __post_init__(self):
        super().__post_init__()
        if not self.sizes or min(self.sizes) < 1:
            raise ValueError(f"sizes: positive scenario counts, got {list(self.sizes)}")
        if not self.seeds:
            raise ValueError("seeds: at least one")
        if self.min_steps > self.max_steps:  # each in its range: the shared check
            raise ValueError(f"steps: need min_steps <= max_steps, got "
                             f"{self.min_steps}, {self.max_steps}")  # fmt: skip
        if self.protocol not in ("causal", "causal-ego"):
            raise ValueError(f"protocol: causal or causal-ego, got {self.protocol!r}")


def steps_for(cfg: LearningCurveConfig, n: int) -> int:
    """The step budget of a training set of ``n`` scenarios."""
    return int(np.clip(round(cfg.steps_per_scenario * n), cfg.min_steps, cfg.max_steps))


def curve_jobs(cfg: LearningCurveConfig) -> list[dict]:
    """One job per (seed, size, model), seed by seed: the first seed only above
    ``one_seed_above``."""
    out = []
    for i, s in enumerate(cfg.seeds):
        for n in sorted(set(cfg.sizes)):
            if i and n > cfg.one_seed_above:
                continue
            for m in cfg.models:
                out.append({"key": f"{m}-n{n}-s{s}", "model": m, "size": n, "seed": s})
    return out


def _sim(out: Path, name: str, n: int, seed: int, split: str, progress: bool) -> Path:
    """The folder of ``n`` simulated scenarios of ``seed``, all in ``split``, under
    ``out/data``: simulated there part by part (bounded memory) where it is not yet."""
    path = out / "data" / f"{name}-n{n}-s{seed}"
    if not path.exists():
        simulate_to(path, n_scenarios=n, seed=seed, split=split, progress=progress)
    return path


def _real_folders(cfg: LearningCurveConfig, out: Path) -> dict:
    """Data mode (``cfg.data``): the folders under ``out/data`` of the set's validation and test
    splits, of its whole training split (``pool``) and of each size's training set: the first
    ``n`` scenarios of the pool in an order drawn with ``cfg.seed`` (so the sets are nested)."""
    d = out / "data"
    return {"val": d / "val-real", "test": d / "test-real", "pool": d / "train-real",
            **{n: d / f"train-n{n}-real" for n in sorted(set(cfg.sizes))}}  # fmt: skip


def prepare_real_data(cfg: LearningCurveConfig, out: Path) -> LearningCurveConfig:
    """Data mode: read ``cfg.data`` once (split by scenario where it has no split), save the
    folders of :func:`_real_folders` (a rerun with new sizes cuts them from the saved pool),
    refuse a size above the training split's, and return ``cfg`` with the history chosen for
    the data where it was left open."""
    folders = _real_folders(cfg, out)
    note = out / "data" / "real.json"
    if note.exists():
        seen = json.loads(note.read_text())
        if Path(seen["data"]).resolve() != Path(cfg.data).resolve():  # one set, any spelling
            raise ValueError(f"--out: {out} holds the curve of {seen['data']}, not {cfg.data}")
        cfg = replace(cfg, history_s=seen["history_s"])
        order = seen["train_order"]
    else:
        sset = load_data(cfg.data, 0, cfg.seed)
        cfg = with_task_seconds(cfg, sset)
        order = nested_train_order(sset, cfg.seed)
        sset.split("val").save(folders["val"])
        sset.split("test").save(folders["test"])
        sset.split("train").save(folders["pool"])
        write_json(note, {"data": str(Path(cfg.data).resolve()), "history_s": cfg.history_s,
                          "train_order": order})  # fmt: skip
    big = [n for n in sorted(set(cfg.sizes)) if n > len(order)]
    if big:
        raise ValueError(f"--sizes: {big[0]} is more than the {len(order)} training scenarios "
                         f"of {cfg.data}")  # fmt: skip
    missing = [n for n in sorted(set(cfg.sizes)) if not folders[n].exists()]
    if missing:
        pool = ScenarioSet.load(folders["pool"])
        for n in missing:
            pool.subset(order[:n]).save(folders[n])
    return cfg


def _train_folder(cfg: LearningCurveConfig, out: Path, n: int, progress: bool) -> Path:
    if cfg.data:
        return _real_folders(cfg, out)[n]
    return _sim(out, "train", n, cfg.seed, "train", progress)


def _task_config(cfg: LearningCurveConfig) -> TaskConfig:
    return TaskConfig(
        protocol=cfg.protocol,
        history_s=cfg.history_s if cfg.history_s is not None else 3.0,
        horizon_s=cfg.horizon_s,
        eval_t0_step_s=cfg.eval_t0_step_s,
    )


def _eval_sets(cfg: LearningCurveConfig, out: Path, progress: bool):
    """The validation and test task sets, the same for every size, read from their folders
    part by part: simulated with seeds apart from the training pool's, or the data's own
    validation and test splits."""
    tc = _task_config(cfg)
    if cfg.data:
        f = _real_folders(cfg, out)
        return TaskSet(f["val"], tc), TaskSet(f["test"], tc)
    val = _sim(out, "val", cfg.n_val, cfg.seed + 1000, "val", progress)
    test = _sim(out, "test", cfg.n_test, cfg.seed + 2000, "test", progress)
    return TaskSet(val, tc), TaskSet(test, tc)


def _fit_config(cfg: LearningCurveConfig, n: int, seed: int, tuned_fit: dict) -> FitConfig:
    """The budget of ``n`` scenarios, validated about six times (every 10 to 250 steps,
    :func:`~arnp_pyro.inference.svi.fit_config_for`), stopping after ``patience`` validations
    without improvement; a study's tuned fit settings on top."""
    steps = steps_for(cfg, n)
    kw = {"batch_size": cfg.batch_size, "lr": cfg.lr, "patience": cfg.patience,
          **fit_fields(tuned_fit, steps)}  # fmt: skip
    return fit_config_for(steps, seed, **kw)


def _result_file(out: Path, job: dict) -> Path:
    return out / "results" / f"{job['key']}.json"


def _mean_file(out: Path, key: str) -> Path:
    """The predictive means [B, Nt, d] of a job's test forecasts (metres), saved beside its
    result so that the paired comparisons do not predict the test set again."""
    return out / "means" / f"{key}.pt"


def _save_means(path: Path, mean: torch.Tensor) -> None:
    atomic_torch_save(path, {"mean": mean.contiguous()})


def curve_job(job: dict, cfg: LearningCurveConfig, out: Path, threads: int) -> dict:
    """:func:`run_job` in a worker: ``threads`` torch threads, the evaluation sets read from
    ``out/data`` (simulated there before the workers start) once per process."""
    torch.set_num_threads(threads)
    if _result_file(out, job).exists():
        return json.loads(_result_file(out, job).read_text())
    key = ("learning-curve", str(Path(out).resolve()), cfg.data, cfg.seed, cfg.n_val, cfg.n_test,
           cfg.protocol, cfg.history_s, cfg.horizon_s, cfg.eval_t0_step_s)  # fmt: skip
    sets = per_process(key, lambda: _eval_sets(cfg, out, progress=False))
    return run_job(job, cfg, out, sets, progress=False)


def _train_set(cfg: LearningCurveConfig, out: Path, n: int, progress: bool) -> TaskSet:
    """The training task set of ``n`` scenarios, built once per process from its folder (a
    task set holds its tensors alone: 56 KB a scenario, docs/log/performance.md)."""
    key = ("learning-curve-train", str(Path(out).resolve()), cfg.data, cfg.seed, n, cfg.protocol,
           cfg.history_s, cfg.horizon_s, cfg.eval_t0_step_s)  # fmt: skip
    return per_process(key, lambda: TaskSet(_train_folder(cfg, out, n, progress),
                                            _task_config(cfg)))  # fmt: skip


def run_job(job: dict, cfg: LearningCurveConfig, out: Path, sets, progress: bool) -> dict:
    """One training (resumable) and its test scores, saved; a saved result is read back."""
    res_file = _result_file(out, job)
    if res_file.exists():
        return json.loads(res_file.read_text())
    val, test = sets
    train = _train_set(cfg, out, job["size"], progress)
    tuned = read_tuned(cfg.tuned).get(job["model"], {})
    fcfg = _fit_config(cfg, job["size"], job["seed"], tuned.get("fit", {}))
    model, info = train_or_reuse(
        job["model"], out / "runs" / job["key"], train, val, fcfg, seed=job["seed"],
        device=cfg.device, progress=progress, model_overrides=tuned.get("model"),
    )  # fmt: skip
    t = time.time()
    f = collect(model, test, cfg.num_samples, job["seed"])
    predict_s = time.time() - t
    _save_means(_mean_file(out, job["key"]), f.loc.mean(0))  # before the result marks it done
    doc = {
        "job": job,
        "steps_budget": fcfg.steps,
        "training": info,
        "predict_seconds": round(predict_s, 2),
        "predict_tasks_per_second": round(len(test.eval_pairs) / max(predict_s, 1e-9), 1),
        "scores": score_summary(jsonable(scores(f))),
    }
    write_json(res_file, doc)
    return doc


def _results(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "results").glob("*.json"))]


def _metric(doc: dict, group: str, name: str, h: str = "3"):
    b = doc["scores"].get(group) or {}
    if name == "lateral_rmse":
        return (b.get("lateral_rmse") or {}).get(h)
    return b.get(name)


def curve_table(results: list[dict]) -> dict:
    """Per model, per size: mean and sd over seeds of each metric, and the times."""
    cols = {
        "rmse3_crossing": ("crossing", "lateral_rmse", "3"),
        "rmse4_crossing": ("crossing", "lateral_rmse", "4"),
        "nll_crossing": ("crossing", "nll", None),
        "cov90_crossing": ("crossing", "coverage_90_3s", None),
        "rmse3_all": ("all", "lateral_rmse", "3"),
        "nll_all": ("all", "nll", None),
        "cov90_all": ("all", "coverage_90_3s", None),
    }
    tab: dict = {}
    for d in results:
        row = tab.setdefault(d["job"]["model"], {}).setdefault(str(d["job"]["size"]), {})
        for k, (g, n, h) in cols.items():
            row.setdefault(k, []).append(_metric(d, g, n, h or "3"))
        row.setdefault("train_s", []).append(d["training"].get("seconds"))
        row.setdefault("steps", []).append(d["training"].get("steps"))
        row.setdefault("predict_s", []).append(d.get("predict_seconds"))
    out = {}
    for m, sizes in tab.items():
        out[m] = {}
        for n, row in sizes.items():
            out[m][n] = {}
            for k, v in row.items():
                vals = [x for x in v if x is not None]
                out[m][n][k] = {
                    "mean": float(np.mean(vals)) if vals else None,
                    "sd": float(np.std(vals, ddof=1)) if len(vals) > 1 else None,
                    "n": len(vals),
                }
    return out


def _forecasts(cfg, out: Path, test: TaskSet, model: str, size: int, seed: int, cache: dict):
    """The test forecasts' predictive means of the run ``model-n{size}-s{seed}`` (None where it
    has no run), read from its saved means, or collected again for a result saved without them
    (before they were kept); once per report however many comparisons use them."""
    from arnp_pyro.inference.checkpoint import load_run

    key = (model, size, seed)
    if key not in cache:
        name = f"{model}-n{size}-s{seed}"
        run, means = out / "runs" / name, _mean_file(out, name)
        if means.exists():
            mean = torch.load(means, map_location="cpu", weights_only=True)["mean"]
            like = next((v for v in cache.values() if v is not None), None)  # the same tasks
            cache[key] = point_forecasts(test, mean, like=like)
        elif (run / "config.json").exists():
            cache[key] = collect(load_run(run, device=cfg.device)[0], test, cfg.num_samples, seed)
        else:
            cache[key] = None
    return cache[key]


def _paired_at(cfg, out: Path, sets, size: int, against: str, seed: int, cache: dict) -> dict:
    """ARNP minus ``against`` at ``size`` and model seed ``seed``, lateral RMSE paired over the
    test scenarios, on the crossing forecasts and on all, at 3 s and 4 s."""
    fc = {m: _forecasts(cfg, out, sets[1], m, size, seed, cache) for m in ("arnp", against)}
    if any(f is None for f in fc.values()):
        return {}
    res = {}
    for group in ("crossing", "all"):
        if group == "crossing":
            idx = [i for i, p in enumerate(fc["arnp"].phase or []) if p == "crossing"]
            a, b = fc["arnp"].select(idx), fc[against].select(idx)
        else:
            a, b = fc["arnp"], fc[against]
        for h in ("3", "4"):
            r = paired_bootstrap(a, b, float(h), seed=seed)
            if r is not None:
                res[f"{group}_{h}"] = r
    return res


def _paired(cfg, out: Path, sets, results: list[dict]) -> list[dict]:
    """:func:`_paired_at` against every other model of the curve (the floors and the other
    learned models, in ``cfg.models``' order) for every seed, at the largest size and at every
    size above ``one_seed_above`` (the largest with several seeds first); each run's forecasts
    collected once."""
    done = {(d["job"]["model"], d["job"]["size"], d["job"]["seed"]) for d in results}
    sizes = sorted({n for m, n, _ in done if m == "arnp"})
    if not sizes:
        return []
    keep = sorted({sizes[-1], *[n for n in sizes if n >= cfg.one_seed_above]})
    rows, cache = [], {}
    for n in keep:
        for against in [m for m in cfg.models if m != "arnp"]:
            for s in cfg.seeds:
                if ("arnp", n, s) in done and (against, n, s) in done:
                    r = _paired_at(cfg, out, sets, n, against, s, cache)
                    if r:
                        rows.append({"size": n, "against": against, "seed": s, **r})
    return rows


def learning_curve(cfg: LearningCurveConfig, out_dir, progress: bool = True) -> dict:
    """Every job of :func:`curve_jobs` (finished ones read back), then the table, the paired
    comparison (:func:`_paired`), the report and the figure."""
    threads = cfg.threads or worker_threads(cfg.workers)
    torch.set_num_threads(threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.data:  # the real set's splits and nested training sets, saved once
        cfg = prepare_real_data(cfg, out)
    write_json(out / "config.json", asdict(cfg))
    sets = _eval_sets(cfg, out, progress)
    t = time.time()
    jobs = [j for j in curve_jobs(cfg) if not _result_file(out, j).exists()]
    for n in sorted({j["size"] for j in jobs}):  # every training set simulated before the workers
        _train_folder(cfg, out, n, progress)
    if cfg.workers == 1:
        for job in jobs:
            run_job(job, cfg, out, sets, progress)
    else:
        run_parallel(curve_job, [(j, cfg, out, threads) for j in jobs], cfg.workers,
                     "learning curve", progress)  # fmt: skip
    results = _results(out)
    doc = {"config": asdict(cfg), "table": curve_table(results),
           "paired": _paired(cfg, out, sets, results),
           "seconds": round(time.time() - t, 1)}  # fmt: skip
    write_json(out / "learning_curve.json", doc)
    write_curve_report(doc, out)
    return doc


def _cell(v: dict | None, digits: int = 2) -> str:
    """``mean ± sd`` over seeds, the mean alone for one seed, "—" for none."""
    if v and v.get("mean") is not None and v.get("sd") is None:
        return num(v["mean"], digits)
    return mean_sd(v, digits)


def write_curve_report(doc: dict, out: Path) -> None:
    """``learning_curve.md`` and ``learning_curve.png`` from :func:`learning_curve`'s doc."""
    from arnp_pyro.plotting import plot_curves_panel

    table = doc["table"]
    lines = ["# Learning curves", "", "Mean ± sd over seeds; crossing: the forecasts whose "
             "horizon holds the crossing.", ""]  # fmt: skip
    header = ("model", "train scenarios", "seeds", "RMSE 3 s crossing", "RMSE 4 s crossing",
              "NLL crossing", "cov90 crossing", "RMSE 3 s all", "NLL all", "cov90 all",
              "steps", "train s", "predict s")  # fmt: skip
    rows = []
    for m, sizes in table.items():
        for n in sorted(sizes, key=int):
            r = sizes[n]
            rows.append([m, n, r["rmse3_crossing"]["n"], _cell(r["rmse3_crossing"]),
                         _cell(r["rmse4_crossing"]), _cell(r["nll_crossing"]),
                         _cell(r["cov90_crossing"]), _cell(r["rmse3_all"]), _cell(r["nll_all"]),
                         _cell(r["cov90_all"]), _cell(r["steps"], 0), _cell(r["train_s"], 0),
                         _cell(r["predict_s"], 1)])  # fmt: skip
    lines += markdown_table(header, rows)
    if doc.get("paired"):
        lines += ["", "ARNP minus each other model, lateral RMSE paired over the test scenarios "
                  "(the same model seed for both), 95 % interval:", ""]  # fmt: skip
        prow = [[r["size"], r["against"], r["seed"]]
                + [diff_ci(r.get(g)) for g in ("crossing_3", "crossing_4", "all_3", "all_4")]
                for r in doc["paired"]]  # fmt: skip
        lines += markdown_table(("train scenarios", "against", "seed", "crossing 3 s",
                                 "crossing 4 s", "all 3 s", "all 4 s"), prow)  # fmt: skip
    (out / "learning_curve.md").write_text("\n".join(lines) + "\n")
    panels = {}
    for key, label in (("rmse3_crossing", "lateral RMSE 3 s, crossing (m)"),
                       ("nll_crossing", "NLL per point, crossing"),
                       ("cov90_crossing", "90 % coverage 3 s, crossing"),
                       ("rmse3_all", "lateral RMSE 3 s, all (m)")):  # fmt: skip
        panels[label] = {
            m: ([int(n) for n in sorted(s, key=int)],
                [s[n][key]["mean"] for n in sorted(s, key=int)],
                [s[n][key]["sd"] for n in sorted(s, key=int)])
            for m, s in table.items()
        }  # fmt: skip
    if table:
        plot_curves_panel(panels, out / "learning_curve.png", xlabel="training scenarios",
                          refs={"90 % coverage 3 s, crossing": 0.9})  # fmt: skip
