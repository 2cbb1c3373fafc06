# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The data: the simulator against real I-80 lane changes
#
# The built-in simulator (three populated lanes, left and right changes and lane keeping)
# beside the real NGSIM I-80 lane changes when they are present (`ARNP_DATA` pointing at the
# folder that holds `ngsim_i80_lane_change_kinematics/`): the distributions of peak lateral
# speed, lateral-shift duration and speed side by side, and the paper's Fig. 4, many lateral
# trajectories overlaid. `ARNP_NOTEBOOK_SMALL=1` (set by the tests) runs a small setting.

# %%
import os
from pathlib import Path

import numpy as np

from arnp_pyro.data import load_any, simulate
from arnp_pyro.data.readers.kinematics import real_i80_samples
from arnp_pyro.data.stats import (
    compare_table,
    ks_statistics,
    lane_change_samples,
    samples,
    summarise,
)
from arnp_pyro.plotting import plot_trajectory_overlay

SMALL = os.environ.get("ARNP_NOTEBOOK_SMALL") == "1"
N_SCENARIOS = 60 if SMALL else 600
root = os.environ.get("ARNP_DATA")
REAL = Path(root) / "ngsim_i80_lane_change_kinematics" if root else None
REAL = REAL if REAL is not None and (REAL / "leftlc_i80.csv").exists() else None

# %%
sim = simulate(n_scenarios=N_SCENARIOS, seed=0)
print("simulated kinds:", sim.kind_counts())
seqs, speeds = lane_change_samples(sim)
real = real_i80_samples(REAL) if REAL else None
print(compare_table(summarise(seqs, speeds), summarise(*real) if real else None))
ks = ks_statistics(samples(seqs, speeds), samples(*real)) if real else None
print("two-sample Kolmogorov-Smirnov statistics:", ks or "(no real data: set ARNP_DATA)")

# %% [markdown]
# ## Fig. 4: lateral trajectories of many lane changes, aligned at the crossing


# %%
def lateral_tracks(sset, kind, window_s=6.0):
    """(t, lateral offset from the ego's position at t = 0) of each change of ``kind``."""
    e = sset.ego
    ids = set(sset.scenarios.loc[sset.scenarios["kind"] == kind, "scenario_id"])
    out = []
    for _, g in e[e["scenario_id"].isin(ids)].groupby("scenario_id", sort=False):
        t, x = g["t"].to_numpy(), g["x"].to_numpy()
        keep = np.abs(t) <= window_s
        out.append((t[keep], x[keep] - x[np.argmin(np.abs(t))]))
    return out


groups = {f"simulated {k}": lateral_tracks(sim, k) for k in ("left", "right", "keep")}
if REAL:
    real_set = load_any(REAL)
    groups.update({f"real I-80 {k}": lateral_tracks(real_set, k) for k in ("left", "right")})
plot_trajectory_overlay(groups, "fig4_trajectories.png")
{k: len(v) for k, v in groups.items()}

# %% [markdown]
# ## Checks

# %%
counts = sim.kind_counts()
assert sum(counts.values()) == N_SCENARIOS and set(counts) == {"left", "right", "keep"}
left_shift = np.median([x[-1] - x[0] for _, x in groups["simulated left"]])
right_shift = np.median([x[-1] - x[0] for _, x in groups["simulated right"]])
assert left_shift < -2.0 and right_shift > 2.0, (left_shift, right_shift)  # about one lane
keep_shift = np.median([abs(x[-1] - x[0]) for _, x in groups["simulated keep"]])
assert keep_shift < 1.0, keep_shift
if ks is not None:
    # the marginals: at most 0.13 at 600 scenarios; 50 changes alone give about 0.2 by chance.
    # The default's total lateral shift is too narrow (K-S 0.25, every change ends near the lane
    # centre); SimConfig(final_offset_sd=0.8) closes that (tests/test_simulator.py).
    marginals = ("peak_lateral_speed", "shift_duration_10_90", "longitudinal_speed")
    assert max(ks[k] for k in marginals) < (0.3 if SMALL else 0.2), ks
assert os.path.getsize("fig4_trajectories.png") > 10_000
