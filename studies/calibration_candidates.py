"""Candidate fixes of ARNP's overconfidence, one at a time at the same budget (issue 33, item 3).

Every candidate is ARNP with one change, trained on the same simulated training set with the
same steps, batch and seeds, its best validation checkpoint scored on the same test tasks
(``causal``, with neighbours), beside BLR and constant velocity:

* ``eq5``: the default, Trace_ELBO (eq. 5): the decoder is fitted with z from q(z | s_T);
* ``ml``: the predictive log-likelihood, z from the conditional prior (``objective="ml"``, K = 8):
  the forecast is trained as it is made;
* ``iwae``: the importance-weighted bound over q(z | s_T) (K = 8);
* ``floor``: the reference's scale floor, ``min_scale`` 0.1 (normalised units);
* ``modes3``: the mixture decoder, 3 modes per point;
* ``ml_floor_low``: ``ml`` with the decoder's floor at 0.001 instead of 0.01 (normalised units):
  the longitudinal unit is the spread of 4 s displacements (about 15 m), so 0.01 is 0.15 m,
  wider than the errors 0.1-0.5 s ahead;
* ``ml_modes3``: ``ml`` and ``modes3`` together (under ``ml`` a single Gaussian per point must
  widen on lane keeping to cover the changes that may start, and a mixture need not);
* ``ensemble`` (``ensemble_ml``): the equal-weight mixture of the ``eq5`` (``ml``) runs over
  the seeds (no training of its own; needs two seeds or more).

The numbers: the central 90 % interval's coverage of the lateral outcome 3 s ahead and the NLL
per point (nats, both axes), on the crossing forecasts and on all, and the lateral RMSE 3 s
ahead, mean and sd over the seeds. The goal of the issue: crossing coverage in [0.85, 0.95]
with an NLL at most BLR's, without post-hoc scaling.

    python studies/calibration_candidates.py --data SIM --out OUT \\
        --candidates eq5,ml,iwae --seeds 0,1,2 --steps 3000

Each training is resumable and each result is saved as it is made (``OUT/results``), so that
two processes with other ``--seeds`` or ``--candidates`` can share one ``OUT``; the report
(``OUT/candidates.md``) is written from whatever has finished.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from arnp_pyro.data import TaskSet
from arnp_pyro.data.files import atomic_torch_save, atomic_write_bytes
from arnp_pyro.data.tasks import TaskConfig
from arnp_pyro.experiments.common import (
    jsonable,
    load_data,
    score_summary,
    train_or_reuse,
    write_json,
)
from arnp_pyro.inference.evaluate import Forecasts, collect, mixture, scores
from arnp_pyro.inference.svi import fit_config_for
from arnp_pyro.tables import markdown_table, mean_sd, num

__all__ = ["CANDIDATES", "candidate_result", "candidates_table", "main"]

#: eq. 5 as the paper trains it: Trace_ELBO, one particle (each candidate is one change from it)
EQ5 = {"objective": "trace", "num_particles": 1}
#: candidate -> (ARNP config overrides, FitConfig overrides)
CANDIDATES = {
    "eq5": ({}, EQ5),
    "ml": ({}, {"objective": "ml", "num_particles": 8}),
    "iwae": ({}, {"objective": "iwae", "num_particles": 8}),
    "floor": ({"min_scale": 0.1}, EQ5),
    "modes3": ({"n_modes": 3}, EQ5),
    "ml_modes3": ({"n_modes": 3}, {"objective": "ml", "num_particles": 8}),  # two changes
    "ml_floor_low": ({"min_scale": 0.001}, {"objective": "ml", "num_particles": 8}),
}
BASELINES = ("blr", "cv")
#: ensemble -> the candidate whose seeds it mixes
ENSEMBLES = {"ensemble": "eq5", "ensemble_ml": "ml"}


def _summary(f) -> dict:
    return score_summary(jsonable(scores(f)))


def candidate_result(name, sset, task_config, out: Path, seed: int, steps: int,
                     num_samples: int) -> tuple[dict, object]:  # fmt: skip
    """Train (or reuse) one candidate or baseline for one seed; its summary and forecasts."""
    model_over, fit_over = CANDIDATES.get(name, ({}, {}))
    model_name = "arnp" if name in CANDIDATES else name
    train = TaskSet(sset.split("train"), task_config)
    val = TaskSet(sset.split("val"), task_config)
    test = TaskSet(sset.split("test"), task_config)
    fcfg = fit_config_for(steps, seed, **fit_over)
    model, info = train_or_reuse(
        model_name, out / "runs" / f"{name}-s{seed}", train, val, fcfg, seed=seed,
        model_overrides=model_over, progress=True,
    )  # fmt: skip
    f = collect(model, test, num_samples, seed)
    return {"candidate": name, "seed": seed, "steps": steps, "training": info,
            **_summary(f)}, f  # fmt: skip


FIELDS = ("loc", "scale", "samples", "y", "mask", "lead", "scenario", "t0", "phase", "kind")


def _save_forecasts(f: Forecasts, path: Path) -> None:
    atomic_torch_save(path, {k: getattr(f, k) for k in FIELDS})


def _load_forecasts(path: Path) -> Forecasts:
    d = torch.load(path, weights_only=True)  # tensors and lists of strings: no code
    return Forecasts(**{k: d[k] for k in FIELDS})


def _row(name: str, results: list[dict]) -> list:
    def stat(group, key, sub=None):
        v = [r[group][key] if sub is None else r[group][key][sub] for r in results]
        v = [x for x in v if x is not None]
        if len(v) == 1:
            return num(v[0], 2)
        return mean_sd({"mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1))} if v else None)

    return [name, len(results), stat("crossing", "coverage_90_3s"), stat("crossing", "nll"),
            stat("crossing", "lateral_rmse", "3"), stat("all", "coverage_90_3s"),
            stat("all", "nll"), stat("all", "lateral_rmse", "3"),
            results[0]["crossing"]["n"]]  # fmt: skip


def candidates_table(results: dict[str, list[dict]]) -> list[str]:
    header = ("candidate", "seeds", "crossing cov90 3 s", "crossing NLL", "crossing RMSE 3 s (m)",
              "all cov90 3 s", "all NLL", "all RMSE 3 s (m)", "crossing forecasts")  # fmt: skip
    return markdown_table(header, [_row(k, v) for k, v in results.items() if v])


def _saved(out: Path) -> dict[str, list[dict]]:
    res: dict[str, list[dict]] = {}
    for p in sorted((out / "results").glob("*.json")):
        r = json.loads(p.read_text())
        res.setdefault(r["candidate"], []).append(r)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="a simulated set (default: --n-scenarios simulated)")
    p.add_argument("--n-scenarios", type=int, default=1000)
    p.add_argument("--out", required=True)
    p.add_argument("--candidates", default=",".join([*CANDIDATES, *ENSEMBLES]))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--samples", type=int, default=16)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    names = a.candidates.split(",")
    unknown = set(names) - set(CANDIDATES) - set(ENSEMBLES)
    if unknown:
        p.error(f"--candidates: unknown {sorted(unknown)}; known {sorted(CANDIDATES)}, "
                f"{', '.join(ENSEMBLES)}")  # fmt: skip
    seeds = [int(s) for s in a.seeds.split(",")]
    torch.set_num_threads(a.threads)
    out = Path(a.out)
    (out / "results").mkdir(parents=True, exist_ok=True)
    sset = load_data(a.data, a.n_scenarios, 0, out / "data")
    tc = TaskConfig(eval_t0_step_s=0.5)
    for name in [*BASELINES, *[n for n in names if n not in ENSEMBLES]]:
        for seed in seeds[:1] if name in BASELINES else seeds:
            path = out / "results" / f"{name}-s{seed}.json"
            if path.exists():
                continue
            res, f = candidate_result(name, sset, tc, out, seed, a.steps, a.samples)
            if name in ENSEMBLES.values():  # an ensemble's members, before the result that
                # marks the job done (a run cut in between is scored again)
                _save_forecasts(f, out / "runs" / f"{name}-s{seed}" / "test_forecasts.pt")
            write_json(path, res)
    for ens, base in ENSEMBLES.items():
        if ens not in names:
            continue
        parts = [out / "runs" / f"{base}-s{s}" / "test_forecasts.pt" for s in seeds]
        if len(parts) > 1 and all(q.exists() for q in parts):
            members = [_load_forecasts(q) for q in parts]
            res = {"candidate": ens, "seed": seeds, "steps": a.steps,
                   **_summary(mixture(members))}  # fmt: skip
            write_json(out / "results" / f"{ens}.json", res)
    table = candidates_table(_saved(out))
    atomic_write_bytes(out / "candidates.md", ("\n".join(table) + "\n").encode())
    print("\n".join(table))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
