"""Simulator settings against the real I-80 sequences, without a model.

For each settings object (``SimConfig`` overrides as JSON), one simulated set is drawn and
compared with the real train and validation splits (the test split is left for the models):

* the two-sample K-S statistics of the four lane-change marginals of ``arnp simulate --stats``
  (peak lateral speed, 10-90 % duration, total shift, speed; against every real change, as there),
  their largest in the table, and beside it the peak lateral acceleration's (how smooth a move
  is, which the four do not see);
* by phase, the K-S statistic of the 3 s lateral deviation from constant velocity, and the
  spread of it that the history leaves unexplained
  (:func:`arnp_pyro.data.stats.cv_deviation_predictability`), beside the real one. A simulator
  whose unexplained spread is smaller than the real one makes the future easier to read from
  the past than it is, and a model trained on it will be too sure of itself on real data;
* whether the simulator's link from history to future holds on the real sequences
  (:func:`arnp_pyro.data.stats.cv_deviation_transfer`: the regression fitted on the simulated
  forecasts, its error on simulated and on real ones; a real error above the simulated one is
  the overconfidence a model trained on the simulator will show);
* how a change goes on in the 3 s after its crossing
  (:func:`arnp_pyro.data.stats.after_crossing_motion`: the shift's quantiles and the share whose
  lateral speed reverses).

    python studies/sim_calibration.py \
        --data ../shared/data/ngsim_i80_lane_change_kinematics \
        --out runs/simcal --n 300 '{"p_abort": 0.0, "drift_max": 0.3}' '{"p_abort": 0.0, ...}'

With ``--reader`` the by-phase and after-crossing statistics are computed on the simulated set
as the real files' reader sees it
(:func:`arnp_pyro.data.readers.kinematics.through_kinematics_reader`:
cut to the real sequences' extents, t = 0 at the half-shift instant, as for the real files,
where the simulator's own t = 0 is the marking crossing); the marginals stay those of
``arnp simulate --stats``.

Writes ``OUT/calibration.json`` and prints a markdown table; simulated sets are cached in OUT.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["main", "compare"]

PHASES = ("before", "crossing", "after")


def compare(sim, real_fit, real_changes, reader: bool = False) -> dict:
    """The statistics of one simulated set against the real ones (see the module docstring)."""
    from scipy.stats import ks_2samp

    from arnp_pyro.data.readers.kinematics import through_kinematics_reader
    from arnp_pyro.data.stats import (
        after_crossing_motion,
        cv_deviation_predictability,
        cv_deviation_samples,
        cv_deviation_transfer,
        cv_t0_ranges,
        ks_statistics,
        lane_change_samples,
        samples,
    )

    marginals = ks_statistics(samples(*lane_change_samples(sim)), samples(*real_changes))
    if reader:
        sim = through_kinematics_reader(sim, like=real_fit, seed=0)
    rng = cv_t0_ranges(real_fit)
    here, there = cv_deviation_samples(sim, t0_range=rng), cv_deviation_samples(real_fit)
    pred = cv_deviation_predictability(sim, t0_range=rng)
    return {
        "ks_marginals": marginals,
        "ks_deviation": {
            p: float(ks_2samp(here[p], there[p]).statistic)
            for p in PHASES
            if len(here.get(p, ())) and len(there.get(p, ()))
        },
        "unexplained_sd": {p: v["residual_sd"] for p, v in pred.items()},
        "deviation_sd": {p: v["sd"] for p, v in pred.items()},
        "after_crossing": after_crossing_motion(sim),
        "transfer": cv_deviation_transfer(sim, real_fit, t0_range=rng),
    }


def _table(rows: dict, real: dict) -> str:
    from arnp_pyro.data.stats import MARGINALS
    from arnp_pyro.tables import markdown_table

    head = ["settings", "K-S marginals (max)", "K-S peak lateral acceleration",
            *(f"K-S dev. {p}" for p in PHASES),
            *(f"unexplained / total, {p}" for p in (*PHASES, "changes")),
            "3 s after the crossing: shift p10 / p50 / p90 (m), reverses",
            "sim-fitted regression RMSE, crossing: sim / real (m)",
            "the same, changes: sim / real (m)"]  # fmt: skip

    def cells(r):
        out = []
        for p in (*PHASES, "changes"):
            u, s = r["unexplained_sd"].get(p), r["deviation_sd"].get(p)
            out.append("-" if u is None else f"{u:.2f} / {s:.2f}")
        m = r.get("after_crossing", {"n": 0})
        if m["n"]:
            q = " / ".join(f"{m[f'shift_p{k}']:.2f}" for k in (10, 50, 90))
            out.append(f"{q}, {m['reversal']:.3f}")
        else:
            out.append("-")
        for p in ("crossing", "changes"):
            t = r.get("transfer", {}).get(p)
            out.append("-" if t is None else f"{t['sim_rmse']:.2f} / {t['real_rmse']:.2f}")
        return out

    table = []
    for name, r in rows.items():
        ks = [f"{r['ks_deviation'].get(p, float('nan')):.3f}" for p in PHASES]
        m = r["ks_marginals"]
        acc = m.get("peak_lateral_acceleration", float("nan"))
        table.append([f"`{name}`", f"{max(m[k] for k in MARGINALS):.3f}", f"{acc:.3f}", *ks,
                      *cells(r)])  # fmt: skip
    table.append(["real (train + val)", "-", "-", *(["-"] * len(PHASES)), *cells(real)])
    return "\n".join(markdown_table(head, table))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("settings", nargs="+", help="SimConfig overrides, one JSON object each")
    ap.add_argument("--data", required=True, help="the real I-80 kinematics folder")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=300, help="simulated scenarios per setting")
    ap.add_argument("--seed", type=int, default=11, help="simulator seed")
    ap.add_argument("--split-seed", type=int, default=0, help="the real splits' seed")
    ap.add_argument(
        "--reader", action="store_true", help="by-phase statistics through the real files' reader"
    )
    a = ap.parse_args(argv)

    from arnp_pyro.data import load_any
    from arnp_pyro.data.readers.kinematics import real_i80_samples
    from arnp_pyro.data.scenario_set import ScenarioSet
    from arnp_pyro.data.simulator import simulate
    from arnp_pyro.data.stats import after_crossing_motion, cv_deviation_predictability
    from arnp_pyro.experiments.sim2real import settings_digest

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    real = load_any(a.data, split_seed=None).with_split(seed=a.split_seed)
    test = set(real.split("test").scenarios["scenario_id"])
    real_fit = real.subset([s for s in real.scenarios["scenario_id"] if s not in test])
    real_changes = real_i80_samples(a.data)
    rp = cv_deviation_predictability(real_fit)
    real_row = {"unexplained_sd": {p: v["residual_sd"] for p, v in rp.items()},
                "deviation_sd": {p: v["sd"] for p, v in rp.items()},
                "after_crossing": after_crossing_motion(real_fit)}  # fmt: skip
    rows = {}
    for text in a.settings:
        over = json.loads(text)
        cache = out / f"sim-n{a.n}-s{a.seed}-{settings_digest(over)}"
        if cache.exists():
            sim = ScenarioSet.load(cache)
        else:
            sim = simulate(n_scenarios=a.n, seed=a.seed, regime="i80", **over).ego_only()
            sim.save(cache)
        rows[json.dumps(over, sort_keys=True)] = compare(sim, real_fit, real_changes, a.reader)
    res = {"n": a.n, "seed": a.seed, "split_seed": a.split_seed, "reader": a.reader,
           "real": real_row, "settings": rows}  # fmt: skip
    (out / "calibration.json").write_text(json.dumps(res, indent=1))
    print(_table(rows, real_row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
