"""``arnp evaluate``: finished runs scored on any readable data set, with the metrics, figures,
paired comparisons and report of :func:`~arnp_pyro.experiments.reproduce.reproduce`."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

from arnp_pyro import __version__
from arnp_pyro.data import SchemaError, TaskSet, load_any
from arnp_pyro.inference.checkpoint import load_run, read_run_config
from arnp_pyro.inference.evaluate import evaluate

from .common import jsonable, write_json
from .reproduce import comparison_figures, comparison_numbers
from .reproduce_report import write_report

__all__ = ["evaluate_runs"]


def evaluate_runs(
    runs: list,
    data,
    out_dir,
    num_samples: int = 32,
    seed: int = 0,
    split: str = "test",
    device: str = "cpu",
    figures: bool = True,
) -> dict:
    """Evaluate existing run directories on any readable data set (``arnp evaluate``): the
    metrics of ``reproduce`` for each run (recalibrations fitted on the set's validation split
    when ``split`` is ``test``), its figures and paired comparisons for the models given, and
    ``report.md`` (an evaluation report)."""
    out = Path(out_dir)
    names = [read_run_config(r)["model"] for r in runs]  # every run readable, before any work
    full = load_any(data, split_seed=None)
    if split != "all" and not set(full.scenarios["split"]) >= {split}:
        full = full.with_split(seed=seed)
    sset = full if split == "all" else full.split(split)
    has_val = split == "test" and "val" in set(full.scenarios["split"])
    val = full.split("val") if has_val else None
    metrics = {
        "schema_version": 2,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": {"runs": [str(r) for r in runs], "data": str(data), "split": split},
        "versions": {"arnp-pyro": __version__},
        "protocols": {},
        "data": {
            "source": str(data),
            "scenarios": {split: len(sset), **({"val": len(val)} if val is not None else {})},
            "split_seed": seed,
            "has_neighbours": sset.has_neighbours,
        },
    }
    t = time.time()
    trained, task_settings = {}, {}
    labels = [f"{n}@{Path(r).name}" if names.count(n) > 1 else n for r, n in zip(runs, names)]
    for run, name in zip(runs, labels, strict=True):  # two runs of one model: by their folders
        model, tc, cfg = load_run(run, device=device)
        tc.eval_t0_step_s = 0.5
        pm = metrics["protocols"].setdefault(tc.protocol, {"models": {}})
        try:
            tasks = TaskSet(sset, tc)
            vt = TaskSet(val, tc) if val is not None else None
        except SchemaError as e:
            pm.setdefault("skipped_runs", {})[str(run)] = str(e)
            continue
        for k in ("history_s", "horizon_s"):
            task_settings.setdefault(k, set()).add(getattr(tc, k))
        res = evaluate(model, tasks, vt, num_samples, seed)
        trained[(tc.protocol, name)] = (model, res.pop("_forecasts"), tasks)
        pm["models"][name] = {**jsonable(res), "training": {"run": str(run)}}
    if not trained:  # every run skipped: say why, and write nothing
        why = "; ".join(f"{r}: {e}" for pm in metrics["protocols"].values()
                        for r, e in pm.get("skipped_runs", {}).items())  # fmt: skip
        raise SchemaError(f"{data}: no run given fits these data ({why})")
    for k, v in task_settings.items():  # one value, or each run's
        metrics["config"][k] = next(iter(v)) if len(v) == 1 else sorted(v)
    out.mkdir(parents=True, exist_ok=True)
    if trained:
        jobs = SimpleNamespace(protocols=list(metrics["protocols"]), models=labels, quick=False,
                               seed=seed, workers=1)  # fmt: skip
        comparison_numbers(jobs, metrics["protocols"], trained)
        if figures:
            metrics["figures"] = comparison_figures(
                jobs, metrics["protocols"], trained, out / "figures"
            )
    metrics["seconds"] = round(time.time() - t, 1)
    write_json(out / "metrics.json", metrics)
    write_report(metrics, out / "report.md", title="evaluation report")
    return metrics
