"""Does a predictive that knows the manoeuvre hold its intervals on real lane changes?

On the site of an ``arnp transfer`` run (its ``data/real`` and its runs), ARNP with the
manoeuvre-mode decoder (``manoeuvre_modes``: three trajectory modes, left / keep / right,
trained with the manoeuvre labels) is trained with the very settings of the transfer's
real-only ARNP (the unimodal ARNP of the paper, the ablation), one run a seed. Both, and the
transfer's CV and BLR floors, are scored on the site's test split, the seeds pooled:

* RMSE, NLL, 90 % / 50 % coverage with intervals over scenarios, on all forecasts, crossings
  and keeps, as trained, under the marginal split-conformal factor and under the Mondrian one
  (groups known at t0), each fitted on the validation split;
* coverage in each group known at t0;
* the expected calibration error of the lane-change probabilities 3 s ahead;
* paired differences of the crossing RMSE at 3 s (modes minus unimodal, minus CV).

    python studies/manoeuvre_modes.py --transfer-out DIR --out DIR [--seeds 0,1,2] [--model M]

``--model`` (default ``arnp``): the registered model given the decoder, against that model's own
real-only runs of the transfer (``arnp-blr``: ARNP on the linear floor's mean).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from arnp_pyro.data import ScenarioSet
from arnp_pyro.experiments.common import (
    JobSettings,
    job_fit_config,
    jsonable,
    task_sets,
    train_or_reuse,
    with_task_seconds,
    write_json,
)
from arnp_pyro.experiments.transfer import TransferConfig, concat_forecasts
from arnp_pyro.inference.checkpoint import load_run
from arnp_pyro.inference.compare import paired_bootstrap
from arnp_pyro.inference.conditional import (
    MondrianConformal,
    forecast_group,
    group_coverage,
    manoeuvre_scores,
    t0_features,
)
from arnp_pyro.inference.evaluate import collect, spread_scaled
from arnp_pyro.inference.intent_calibration import intent_of_forecasts
from arnp_pyro.inference.recalibration import fit_coverage_scaling

MODES = {"n_modes": 3, "mode_weights": "trajectory", "manoeuvre_modes": True}


def _tasks(transfer_out: Path, eval_t0_step_s: float | None = None):
    """The site's (train, val, test) tasks, and the transfer's settings, as the transfer made
    them (its defaults where its transfer.json is not written yet); ``eval_t0_step_s``: the
    forecasts' spacing instead of the transfer's (the same trained runs, scored on more or fewer
    forecasts)."""
    real = ScenarioSet.load(transfer_out / "data" / "real")
    done = transfer_out / "transfer.json"
    c = json.loads(done.read_text())["config"] if done.exists() else {}
    d = TransferConfig.__dataclass_fields__
    c = {k: c.get(k, d[k].default) for k in ("history_s", "horizon_s", "eval_t0_step_s",
                                             "steps", "batch_size", "lr")}  # fmt: skip
    if eval_t0_step_s is not None:
        c["eval_t0_step_s"] = eval_t0_step_s
    settings = JobSettings(history_s=c["history_s"], horizon_s=c["horizon_s"],
                           eval_t0_step_s=c["eval_t0_step_s"])  # fmt: skip
    protocol = "causal" if real.has_neighbours else "causal-ego"
    return task_sets(real, with_task_seconds(settings, real), protocol), c


def _calibrated(model, val, test, num_samples: int, seed: int) -> dict:
    """{calibration: forecasts of ``test``} (as trained, marginal conformal, Mondrian) and the
    Mondrian groups of the test forecasts."""
    f = collect(model, test, num_samples, seed)
    fv = collect(model, val, num_samples, seed + 7919)
    conf = fit_coverage_scaling(fv.loc, fv.scale, fv.y, fv.mask, 0.9)
    mc = MondrianConformal.fit(fv, t0_features(val, fv), 0.9)
    xt = t0_features(test, f)
    return {"none": f, "conformal": spread_scaled(f, conf), "mondrian": mc.apply(f, xt)}, mc.groups(
        xt
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--transfer-out", required=True, help="the output folder of arnp transfer")
    p.add_argument("--out", required=True, help="output folder (reuses its runs)")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (those of the transfer run)")
    p.add_argument("--num-samples", type=int, default=32, help="predictive samples a forecast")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--model", default="arnp",
                   help="the model given the modes (its transfer runs: the ablation)")  # fmt: skip
    p.add_argument("--train-only", action="store_true", help="train the runs, score nothing")
    p.add_argument("--eval-t0-step-s", type=float, default=None,
                   help="seconds between scored forecasts (default: the transfer's)")  # fmt: skip
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    src, out = Path(a.transfer_out), Path(a.out)
    if not (src / "data" / "real").exists():
        sys.exit(f"error: {src}: no data/real (the output folder of `arnp transfer`)")
    (tr, va, te), c = _tasks(src, a.eval_t0_step_s)
    seeds = [int(s) for s in a.seeds.split(",")]
    base, modes = a.model, f"{a.model}-modes"
    missing = [s for s in seeds if not (src / "runs" / f"s{s}" / base / "real").exists()]
    if missing:
        sys.exit(f"error: {src}: no real-only {base} run of seeds {missing} (--model, --seeds)")
    runs = {base: [], modes: [], "cv": [], "blr": []}
    for s in seeds:
        fcfg = job_fit_config(c["steps"], c["batch_size"], c["lr"], s)
        train_or_reuse(base, out / "runs" / f"s{s}" / modes, tr, va, fcfg, seed=s,
                       model_overrides=MODES, progress=True)  # fmt: skip
        runs[modes].append(out / "runs" / f"s{s}" / modes)
        for m in (base, "cv", "blr"):
            runs[m].append(src / "runs" / f"s{s}" / m / "real")
    if a.train_only:
        return 0
    if not (src / "transfer.json").exists():
        sys.exit(f"error: {src}: no transfer.json yet (its runs are to be scored beside these)")
    pooled, groups = {}, {}
    for name, dirs in runs.items():
        parts, gs = {}, []
        for s, d in zip(seeds, dirs, strict=True):
            model = load_run(d)[0]
            by, g = _calibrated(model, va, te, a.num_samples, s)
            for k, v in by.items():
                parts.setdefault(k, []).append(v)
            gs += g
        pooled[name] = {k: concat_forecasts(v) for k, v in parts.items()}
        groups[name] = gs
    res = {"site": str(src), "seeds": seeds, "steps": c["steps"],
           "eval_t0_step_s": c["eval_t0_step_s"], "models": {}}  # fmt: skip
    for name, by in pooled.items():
        res["models"][name] = {
            "scores": {k: manoeuvre_scores(f, 3.0, 0) for k, f in by.items()},
            "groups": {k: group_coverage(f, groups[name], 3.0, 0.9) for k, f in by.items()},
            "intent_3s": intent_of_forecasts(by["none"], _repeat(te, len(seeds)), 3.0),
        }
    cr = {k: forecast_group(v["none"], "crossing") for k, v in pooled.items()}
    res["paired_crossing_3s"] = {
        f"{a_} - {b_}": paired_bootstrap(cr[a_], cr[b_], 3.0)
        for a_, b_ in ((modes, base), (modes, "cv"), (base, "cv"), (modes, "blr"))
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "manoeuvre_modes.json", jsonable(res))
    print(json.dumps(jsonable(res["paired_crossing_3s"]), indent=1))
    return 0


class _repeat:
    """A task set whose evaluation tasks are ``tasks``' repeated ``k`` times (the pooled
    seeds' forecasts are of the same tasks, one seed after the other)."""

    def __init__(self, tasks, k: int):
        self._t, self.eval_pairs = tasks, list(tasks.eval_pairs) * k
        self.scenarios = tasks.scenarios

    def batch(self, pairs, **kw):
        return self._t.batch(pairs, **kw)


if __name__ == "__main__":
    sys.exit(main())
