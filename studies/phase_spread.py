"""Does a trained model's spread follow the manoeuvre? Its 3 s lateral predictive s.d. and its
standardised errors, by phase, on simulated validation and test scenarios and the real test split.

For each forecast the predictive is the equal mixture of the S samples' Gaussians (mean of the
means; s.d. from the mean variance plus the variance of the means). Per phase the script prints
the median predictive s.d., the s.d. of the standardised errors (1 for a calibrated Gaussian),
the 90 % coverage, the model's lateral RMSE at 3 s and that of constant velocity on the same
scenarios (:func:`arnp_pyro.data.stats.cv_deviation_samples`, the same forecast-time grid).

    python studies/phase_spread.py --run runs/s2r/run-arnp-... \
        --sim runs/s2r/sim-... \
        --data ../shared/data/ngsim_i80_lane_change_kinematics

Writes ``RUN/phase_spread.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

__all__ = ["main", "at_lead"]

PHASES = ("before", "crossing", "after", "keep")


def at_lead(f, lead_s: float = 3.0) -> tuple[np.ndarray, ...]:
    """(mean, s.d., truth, phase) of the lateral predictive ``lead_s`` ahead, one per forecast
    that has that target frame."""
    j = (f.lead - lead_s).abs().argmin(1)  # [B]
    b = torch.arange(f.y.shape[0])
    loc, sc = f.loc[:, b, j, 0], f.scale[:, b, j, 0]  # [S, B] lateral
    m = loc.mean(0)
    sd = (sc.pow(2).mean(0) + loc.var(0, unbiased=False)).sqrt()
    ok = f.mask[b, j] & ((f.lead[b, j] - lead_s).abs() < 1e-3)
    y = f.y[b, j, 0]
    return m[ok].numpy(), sd[ok].numpy(), y[ok].numpy(), np.asarray(f.phase)[ok.numpy()]


def _rows(f, sset) -> dict:
    from arnp_pyro.data.stats import cv_deviation_samples

    m, sd, y, ph = at_lead(f)
    cv = cv_deviation_samples(sset)
    out = {}
    for p in PHASES:
        k = ph == p
        if not k.any():
            continue
        z = (y[k] - m[k]) / sd[k]
        d = cv.get(p, np.zeros(0))
        out[p] = {
            "n": int(k.sum()),
            "median_sd": float(np.median(sd[k])),
            "z_sd": float(z.std()),
            "coverage_90": float(np.mean(np.abs(z) < 1.6449)),
            "rmse": float(np.sqrt(np.mean((y[k] - m[k]) ** 2))),
            "cv_rmse": float(np.sqrt(np.mean(d**2))) if len(d) else float("nan"),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a trained run folder")
    ap.add_argument("--sim", required=True, help="the simulated set the run was trained on")
    ap.add_argument("--data", required=True, help="the real I-80 kinematics folder")
    ap.add_argument("--scenarios", type=int, default=300, help="simulated, per split")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)

    from arnp_pyro.data import TaskConfig, TaskSet, load_any
    from arnp_pyro.data.scenario_set import ScenarioSet
    from arnp_pyro.inference.checkpoint import load_run
    from arnp_pyro.inference.evaluate import collect
    from arnp_pyro.tables import markdown_table, num

    tc = TaskConfig(protocol="causal", history_s=3.0, horizon_s=4.0, eval_t0_step_s=0.5)
    sim = ScenarioSet.load(a.sim)
    real = load_any(a.data, split_seed=None).with_split(seed=a.seed)
    model = load_run(a.run)[0]

    def first(split):
        ids = list(sim.split(split).scenarios["scenario_id"])[: a.scenarios]
        return sim.split(split).subset(ids)

    res = {}
    for name, s in (("sim_val", first("val")), ("sim_test", first("test")),
                    ("real_test", real.split("test"))):  # fmt: skip
        res[name] = _rows(collect(model, TaskSet(s, tc), 32, a.seed), s)
    Path(a.run, "phase_spread.json").write_text(json.dumps(res, indent=1))
    keys = ("median_sd", "z_sd", "coverage_90", "rmse", "cv_rmse")
    table = [[name, p, r["n"], *(num(r[k], 2) for k in keys)]
             for name, rows in res.items() for p, r in rows.items()]  # fmt: skip
    header = ("set", "phase", "n", "median s.d. (m)", "s.d. of z", "cov90", "RMSE (m)",
              "CV RMSE (m)")  # fmt: skip
    print("\n".join(markdown_table(header, table)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
