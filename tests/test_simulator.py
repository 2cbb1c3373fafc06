import numpy as np
import pandas as pd
import pytest

from arnp_pyro.data import simulate
from arnp_pyro.data.kinematics import real_i80_stats
from arnp_pyro.data.simulator import LANE_WIDTH
from arnp_pyro.data.stats import summarise


def test_same_seed_same_numbers_different_seed_different():
    a = simulate(n_scenarios=3, seed=11)
    b = simulate(n_scenarios=3, seed=11)
    c = simulate(n_scenarios=3, seed=12)
    pd.testing.assert_frame_equal(a.frames, b.frames)
    assert not np.allclose(a.frames["y"].to_numpy(), c.frames["y"].to_numpy())


def test_scenario_depends_only_on_seed_and_index():
    a = simulate(n_scenarios=2, seed=5)
    b = simulate(n_scenarios=4, seed=5)
    sid = a.scenarios["scenario_id"][1]
    fa = a.frames[a.frames["scenario_id"] == sid].reset_index(drop=True)
    fb = b.frames[b.frames["scenario_id"] == sid].reset_index(drop=True)
    pd.testing.assert_frame_equal(fa, fb)


def test_crossing_at_t0_and_window(small_sim):
    f = small_sim.frames
    for sid, d in zip(small_sim.scenarios["scenario_id"], small_sim.scenarios["direction"]):
        e = f[(f["scenario_id"] == sid) & (f["role"] == "ego")]
        assert len(e) == 201
        assert e["t"].iloc[0] == pytest.approx(-10.0) and e["t"].iloc[-1] == pytest.approx(10.0)
        lane = e["lane_id"].to_numpy()
        t = e["t"].to_numpy()
        k = int(np.flatnonzero(np.abs(t) < 1e-9)[0])
        assert lane[k] != lane[k - 1], "the lane id must change at t = 0"
        # direction matches the lateral motion (x grows to the right)
        dx = e["x"].iloc[-1] - e["x"].iloc[0]
        assert (dx < 0) == (d == "left")
        assert 2.5 < abs(dx) < 4.8
        # the marking lies between the positions just before and at the crossing
        marking = min(lane[k], lane[k - 1]) * LANE_WIDTH
        x = e["x"].to_numpy()
        assert min(x[k - 1], x[k]) <= marking <= max(x[k - 1], x[k])


def test_regimes_speeds():
    f80 = simulate(n_scenarios=15, seed=1, regime="i80").frames
    f101 = simulate(n_scenarios=15, seed=1, regime="us101").frames
    v80 = f80[f80["role"] == "ego"]["vy"].median()
    v101 = f101[f101["role"] == "ego"]["vy"].median()
    assert 4 < v80 < 11 and 11 < v101 < 18


def test_target_follower_reacts_courteous_yields_sooner_than_assertive():
    # the same drivers and platoons; only the target-lane follower's reaction differs
    courteous = simulate(n_scenarios=16, seed=3, p_courteous=1.0, p_assertive=0.0)
    assertive = simulate(n_scenarios=16, seed=3, p_courteous=0.0, p_assertive=1.0)

    def wait(s):  # seconds from the intention to the start of the manoeuvre
        sc = s.scenarios
        return float((sc["maneuver_start_t"] - sc["intention_t"]).mean())

    sc = courteous.scenarios
    assert (sc["intention_t"] <= sc["maneuver_start_t"]).all()
    assert wait(courteous) + 1.0 < wait(assertive), (wait(courteous), wait(assertive))


def test_noise_option_changes_positions_not_truth_statistics():
    a = simulate(n_scenarios=2, seed=4)
    b = simulate(n_scenarios=2, seed=4, noise=True)
    ea = a.frames[a.frames["role"] == "ego"]
    eb = b.frames[b.frames["role"] == "ego"]
    d = eb["x"].to_numpy() - ea["x"].to_numpy()
    assert 0.03 < d.std() < 0.2


def _sim_stats(n, seed):
    s = simulate(n_scenarios=n, seed=seed, regime="i80")
    e = s.frames[s.frames["role"] == "ego"]
    seqs = []
    for _, g in e.groupby("scenario_id", sort=False):
        t = g["t"].to_numpy()
        seqs.append(g["vx"].to_numpy()[(t >= -5) & (t <= 5)])
    return summarise(seqs, e["vy"].to_numpy())


def test_i80_regime_matches_real_ngsim_i80(real_folder):
    real = real_i80_stats(real_folder)
    sim = _sim_stats(60, seed=0)
    for key in ("peak_lateral_speed", "shift_duration_10_90", "longitudinal_speed"):
        lo, hi = real[key]["p25"], real[key]["p75"]
        assert lo <= sim[key]["p50"] <= hi, (key, sim[key], real[key])
