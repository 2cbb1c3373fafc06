import hashlib

import numpy as np
import pandas as pd
import pytest

from arnp_pyro.data import simulate
from arnp_pyro.data.readers.kinematics import real_i80_samples
from arnp_pyro.data.simulator import LANE_WIDTH
from arnp_pyro.data.stats import (
    MARGINALS,
    ks_statistics,
    lane_change_samples,
    samples,
    summarise,
)


def test_same_seed_same_numbers_different_seed_different():
    a = simulate(n_scenarios=3, seed=11)
    b = simulate(n_scenarios=3, seed=11)
    c = simulate(n_scenarios=3, seed=12)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    assert not np.allclose(a.ego["y"].to_numpy(), c.ego["y"].to_numpy())


def test_scenario_depends_only_on_seed_and_index():
    a = simulate(n_scenarios=2, seed=5)
    b = simulate(n_scenarios=4, seed=5)
    sid = a.scenarios["scenario_id"][1]
    fa = a.tracks[a.tracks["scenario_id"] == sid].reset_index(drop=True)
    fb = b.tracks[b.tracks["scenario_id"] == sid].reset_index(drop=True)
    pd.testing.assert_frame_equal(fa, fb)


def test_kinds_at_the_configured_shares():
    s = simulate(n_scenarios=80, seed=2)
    k = s.kind_counts()
    n = sum(k.values())
    # defaults: 40 keeps per 205, changes 75 % to the left (binomial 3-sigma bounds)
    assert abs(k.get("keep", 0) / n - 40 / 205) < 3 * np.sqrt(0.2 * 0.8 / n)
    changes = k["left"] + k["right"]
    assert abs(k["left"] / changes - 0.75) < 3 * np.sqrt(0.75 * 0.25 / changes)
    only_keep = simulate(n_scenarios=5, seed=2, keep_fraction=1.0)
    assert set(only_keep.scenarios["kind"]) == {"keep"}


def test_crossing_at_t0_and_window(small_sim):
    for sid, kind in zip(small_sim.scenarios["scenario_id"], small_sim.scenarios["kind"]):
        e = small_sim.ego[small_sim.ego["scenario_id"] == sid]
        assert len(e) == 201
        assert e["t"].iloc[0] == pytest.approx(-10.0) and e["t"].iloc[-1] == pytest.approx(10.0)
        lane = e["lane_id"].to_numpy()
        t = e["t"].to_numpy()
        x = e["x"].to_numpy()
        k = int(np.flatnonzero(np.abs(t) < 1e-9)[0])
        if kind == "keep":
            assert len(set(lane)) == 1 and np.ptp(x) < LANE_WIDTH / 2
            continue
        assert lane[k] != lane[k - 1], "the lane id must change at t = 0"
        dx = x[-1] - x[0]
        assert (dx < 0) == (kind == "left")
        assert 2.3 < abs(dx) < 5.0
        marking = min(lane[k], lane[k - 1]) * LANE_WIDTH
        assert min(x[k - 1], x[k]) <= marking <= max(x[k - 1], x[k])


def test_velocities_are_backward_differences(small_sim):
    e = small_sim.ego[small_sim.ego["scenario_id"] == small_sim.scenarios["scenario_id"][0]]
    x, vx = e["x"].to_numpy(), e["vx"].to_numpy()
    assert np.allclose(vx[1:], np.diff(x) / 0.1)


def test_regimes_speeds():
    v80 = simulate(n_scenarios=15, seed=1, regime="i80").ego["vy"].median()
    v101 = simulate(n_scenarios=15, seed=1, regime="us101").ego["vy"].median()
    assert 4 < v80 < 11 and 11 < v101 < 18


def test_target_follower_reacts_courteous_yields_sooner_than_assertive():
    # the same drivers and platoons; only the target-lane follower's reaction differs
    courteous = simulate(n_scenarios=24, seed=3, p_courteous=1.0, p_assertive=0.0, p_abort=0.0)
    assertive = simulate(n_scenarios=24, seed=3, p_courteous=0.0, p_assertive=1.0, p_abort=0.0)

    def wait(s):  # seconds from the intention to the start of the manoeuvre
        sc = s.scenarios[s.scenarios["kind"] != "keep"]
        return float((sc["maneuver_start_t"] - sc["intention_t"]).mean())

    sc = courteous.scenarios[courteous.scenarios["kind"] != "keep"]
    assert (sc["intention_t"] <= sc["maneuver_start_t"]).all()
    assert wait(courteous) + 1.0 < wait(assertive), (wait(courteous), wait(assertive))


def test_noise_option_changes_positions():
    a = simulate(n_scenarios=2, seed=4)
    b = simulate(n_scenarios=2, seed=4, noise=True)
    d = b.ego["x"].to_numpy() - a.ego["x"].to_numpy()
    assert 0.03 < d.std() < 0.2


def test_lateral_variability_switches():
    base = simulate(n_scenarios=30, seed=6)
    sc = base.scenarios
    assert sc["aborted_attempt"].any() and sc["two_phase"].any()
    plain = simulate(
        n_scenarios=30, seed=6, p_abort=0.0, p_two_phase=0.0, asymmetry_sigma=0.0, drift_max=0.0
    )
    assert not plain.scenarios["aborted_attempt"].any()
    assert not plain.scenarios["two_phase"].any()


@pytest.fixture(scope="module")
def i80_200():
    """200 scenarios of the default simulator (the ``i80`` regime)."""
    return simulate(n_scenarios=200, seed=0, regime="i80")


def test_i80_regime_matches_real_ngsim_i80(real_folder, i80_200):
    """Medians inside the real interquartile ranges and two-sample Kolmogorov-Smirnov
    statistics at most 0.15 against the 165 real I-80 lane changes."""
    real = real_i80_samples(real_folder)
    sim = lane_change_samples(i80_200)
    rs, ss = summarise(*real), summarise(*sim)
    marginals = ("peak_lateral_speed", "shift_duration_10_90", "longitudinal_speed")
    for key in marginals:
        assert rs[key]["p25"] <= ss[key]["p50"] <= rs[key]["p75"], (key, ss[key], rs[key])
    ks = ks_statistics(samples(*sim), samples(*real))
    assert max(ks[k] for k in marginals) <= 0.15, ks


def test_end_offset_setting_matches_the_real_total_shift(real_folder, i80_200):
    """The default simulator ends every change near the target lane's centre (end offset s.d.
    0.15 m): its total lateral shifts are too alike (K-S 0.25 against the real changes, whose
    shifts spread from 1.9 to 4.2 m, p10-p90). ``final_offset_sd=0.8`` with committed changes
    (the sim-to-real setting) brings that statistic under 0.15 and keeps the other three there."""
    from arnp_pyro.data import SimConfig

    real = samples(*real_i80_samples(real_folder))
    default = samples(*lane_change_samples(i80_200))
    cfg = SimConfig(n_scenarios=200, seed=0, p_abort=0.0, drift_max=0.3, final_offset_sd=0.8)
    spread = samples(*lane_change_samples(simulate(cfg)))
    assert ks_statistics(default, real)["lateral_shift"] > 0.2
    ks = ks_statistics(spread, real)
    assert max(ks[k] for k in MARGINALS) <= 0.15, ks
    q = np.quantile(spread["lateral_shift"], [0.1, 0.9]) - np.quantile(
        default["lateral_shift"], [0.1, 0.9]
    )
    assert q[0] < -0.4 and q[1] > 0.4, q  # wider on both sides, not shifted


def test_final_offset_sd_is_checked():
    from arnp_pyro.data import SimConfig

    with pytest.raises(ValueError, match="final_offset_sd"):
        SimConfig(final_offset_sd=-0.1)


def test_stopping_at_the_window_end_changes_nothing_simulated():
    """``window_only`` (what ``simulate`` uses) stops each world after its scenario's window and
    gives up attempts that can no longer fit: the same worlds, the same values up to there."""
    from arnp_pyro.data import SimConfig
    from arnp_pyro.data.simulator import simulate_worlds

    cfg = SimConfig(n_scenarios=6, seed=5)
    full, rej_full = simulate_worlds(cfg)
    cut, rej_cut = simulate_worlds(cfg, window_only=True)
    after = int(round(cfg.after_s / 0.1))
    assert rej_cut == rej_full
    for (sa, a), (sb, b) in zip(full, cut, strict=True):
        assert sa == sb and a.kind == b.kind and a.crossing_step == b.crossing_step
        end = b.x.shape[0]
        assert end == a.crossing_step + after + 1 < a.x.shape[0]
        for name in ("x", "y", "v", "a"):
            assert np.array_equal(getattr(a, name)[:end], getattr(b, name))


def test_shift_classes_sort_changes_by_their_net_shift(small_sim):
    """Every simulated change moves about one lane; a change made to move the other way, one
    made to move twice as far and one flattened to stay in its lane are counted as such."""
    from arnp_pyro.data import ScenarioSet
    from arnp_pyro.data.stats import net_shift_lanes, shift_classes

    n_changes = int((small_sim.scenarios["kind"] != "keep").sum())
    assert shift_classes(small_sim) == {"one_lane": n_changes, "under_half_lane": 0,
                                        "over_1_5_lanes": 0, "wrong_direction": 0}  # fmt: skip
    tr = small_sim.tracks.copy()
    ids = list(net_shift_lanes(small_sim))[:3]
    for sid, how in zip(ids, ("mirror", "double", "flat"), strict=True):
        m = (tr["scenario_id"] == sid) & tr["is_ego"]
        x0 = tr.loc[m, "x"].iloc[0]
        d = tr.loc[m, "x"] - x0
        tr.loc[m, "x"] = x0 + {"mirror": -d, "double": 2 * d, "flat": 0.1 * d}[how]
    bad = ScenarioSet(tr, small_sim.scenarios.copy(), dict(small_sim.meta), "test")
    assert shift_classes(bad) == {"one_lane": n_changes - 3, "under_half_lane": 1,
                                  "over_1_5_lanes": 1, "wrong_direction": 1}  # fmt: skip


def test_real_i80_changes_by_net_shift(real_folder):
    """Of the 165 labelled real I-80 changes, 142 move about one lane in the labelled
    direction; the rest hardly move (16), move two lanes (3) or the other way (4)."""
    from arnp_pyro.data import load_any
    from arnp_pyro.data.stats import shift_classes

    want = {"one_lane": 142, "under_half_lane": 16, "over_1_5_lanes": 3, "wrong_direction": 4}
    assert shift_classes(load_any(real_folder)) == want


def test_final_offset_mean_moves_where_every_change_ends():
    """``final_offset_mean`` -0.4 m ends each change 0.4 m short of the target lane's centre,
    in its own direction, and changes no other draw: the same scenarios, the same net shifts
    less 0.4 m (the ego keeps 0.3 of its in-lane weave during the move, and a nearer target
    moves the crossing, so the window, a little: hence the tolerances)."""
    from arnp_pyro.data.stats import net_shift_lanes

    over = dict(n_scenarios=12, seed=3, keep_fraction=0.0, final_offset_sd=0.0)
    a = net_shift_lanes(simulate(**over))
    b = net_shift_lanes(simulate(**over, final_offset_mean=-0.4))
    assert a.keys() == b.keys() and len(a) == 12
    d = np.array([b[k] - a[k] for k in a]) * LANE_WIDTH
    assert abs(np.median(d) + 0.4) < 0.01 and np.abs(d + 0.4).max() < 0.1, d
    with pytest.raises(ValueError, match="final_offset_mean"):
        simulate(n_scenarios=1, final_offset_mean=2.0)


def test_finish_ratio_varies_the_second_half_alone():
    """``finish_ratio_sd`` draws the length of a change's second half (from its peak lateral
    speed to its end) apart from the first: up to the crossing, which falls in the first half
    here, the ego moves as without it, and never faster; the second half's length over its
    unvaried length, read from the recorded durations, spreads within the clip that keeps the
    finish from speeding up again or overshooting; keeps are unchanged."""
    over = dict(n_scenarios=24, seed=5, p_two_phase=0.0, asymmetry_sigma=0.0, final_offset_sd=0.0,
                weave_sd_median=0.0)  # fmt: skip
    a, b = simulate(**over), simulate(**over, finish_ratio_sd=0.6)
    assert list(a.scenarios["kind"]) == list(b.scenarios["kind"])
    keeps = a.scenarios.loc[a.scenarios["kind"] == "keep", "scenario_id"]
    ka, kb = (s.tracks[s.tracks["scenario_id"].isin(keeps)] for s in (a, b))
    pd.testing.assert_frame_equal(ka, kb)
    same, moved, ratios = 0, 0, []
    sa, sb = (s.scenarios.set_index("scenario_id") for s in (a, b))
    for sid, ga in a.ego.groupby("scenario_id"):
        if sid in set(keeps):
            continue
        gb = b.ego[b.ego["scenario_id"] == sid]
        xa, xb = (g.set_index("t")["x"] for g in (ga, gb))
        if not np.allclose(xa[xa.index <= 0], xb[xb.index <= 0]):
            continue  # the new length no longer fitted the window: another attempt landed
        same += 1
        # the finish slows down from the first half's peak lateral speed, never speeds up again
        assert gb["vx"].abs().max() <= 1.01 * ga["vx"].abs().max(), sid
        moved += bool(np.abs(xa[xa.index > 0] - xb[xb.index > 0]).max() > 0.05)
        # total = t1 + r (D - t1), t1 = D / 2 for a plain quintic: r = 2 total / D - 1
        ratios.append(2 * sb.loc[sid, "lc_duration_s"] / sa.loc[sid, "lc_duration_s"] - 1)
    changes = int((a.scenarios["kind"] != "keep").sum())
    assert same >= 0.7 * changes and moved >= 0.7 * same
    r = np.array(ratios)
    assert r.min() >= 1.6 / 1.875 - 1e-6 and r.max() <= 2.5 / 1.875 + 1e-6
    assert np.std(np.log(r)) > 0.1
    with pytest.raises(ValueError, match="finish_ratio_sd"):
        simulate(n_scenarios=1, finish_ratio_sd=-0.1)


def _same_until_the_move(ca, cb, n: int, **kw):
    """(index, world of ``ca``, world of ``cb``) for the first ``n`` indices whose ego starts a
    move under both settings, each pair checked identical up to and at the move's start."""
    from arnp_pyro.data.simulator import simulate_world

    for i in range(n):
        wa, wb = simulate_world(ca, i, **kw), simulate_world(cb, i, **kw)
        if wa is None or wb is None or wa.start_step is None or wa.kind == "keep":
            continue
        s = wa.start_step
        assert wb.start_step == s
        np.testing.assert_array_equal(wa.x[: s + 1], wb.x[: s + 1])
        np.testing.assert_array_equal(wa.y[: s + 1], wb.y[: s + 1])
        yield i, wa, wb


def test_settle_corrects_a_change_after_its_crossing_alone():
    """``settle_sd`` moves the ego after its crossing by a draw of its own: up to and at the
    crossing every world is the one without it, nothing but the ego's lateral position moves,
    and once the correction has run (``settle_max_s`` 5 s < the 10 s after the crossing) the
    ego sits the drawn distance further along the change (or back, where it is negative)."""
    from arnp_pyro.data.simulator import SimConfig, simulate_world

    base = dict(seed=4, keep_fraction=0.0, weave_sd_median=0.0)
    ca, cb = SimConfig(**base), SimConfig(**base, settle_mean=-0.2, settle_sd=0.6)
    drawn = []
    for i in range(16):
        wa, wb = simulate_world(ca, i, window_only=True), simulate_world(cb, i, window_only=True)
        if wa is None:
            assert wb is None
            continue
        k, e = wa.crossing_step, wa.ego
        assert wb.crossing_step == k and wa.x.shape == wb.x.shape
        np.testing.assert_array_equal(wa.y, wb.y)
        np.testing.assert_array_equal(wa.x[: k + 1], wb.x[: k + 1])
        others = np.arange(wa.x.shape[1]) != e
        np.testing.assert_array_equal(wa.x[:, others], wb.x[:, others])
        d = (wb.x[:, e] - wa.x[:, e]) * (-1 if wa.kind == "left" else 1)  # along the change
        s = wb.info["settle_m"]
        assert abs(d[-1] - s) < 1e-9, (i, d[-1], s)
        assert abs(d[k + 1]) < 0.01 * abs(s) + 1e-9  # it starts smoothly at the crossing
        drawn.append(s)
    assert len(drawn) >= 6 and np.std(drawn) > 0.2 and min(drawn) < 0 < max(drawn)
    # settle_start "move": the correction starts within the first half of the move, so it may
    # move the crossing; up to the move's start nothing changes (whole simulations, aligned)
    cm = SimConfig(**base, settle_mean=-0.2, settle_sd=0.6, settle_start="move")
    early = 0
    for _, wa, wb in _same_until_the_move(ca, cm, 16):
        e = wa.ego
        d = (wb.x[:, e] - wa.x[:, e]) * (-1 if wa.kind == "left" else 1)
        assert abs(d[-1] - wb.info["settle_m"]) < 1e-9
        early += bool(abs(d[wa.crossing_step]) > 1e-3)  # under way before the crossing
    assert early >= 4
    with pytest.raises(ValueError, match="settle_sd"):
        SimConfig(settle_sd=-0.1)
    with pytest.raises(ValueError, match="settle_start"):
        SimConfig(settle_start="later")
    with pytest.raises(ValueError, match="settle_min_s"):
        SimConfig(settle_min_s=3.0, settle_max_s=2.0)


def test_smooth_start_keeps_the_lateral_speed_continuous_at_the_move_start():
    """``smooth_start`` removes the lateral-speed jump at the move's start (the drift stopped
    at once, the weaving offset counted 1.3 times): on plain quintic moves (one phase, no
    warp) the ego's lateral acceleration stays small around the start in every world, while
    the earlier rule gives spikes of several m/s^2. Everything up to the start is unchanged,
    and the move still ends where it was aimed."""
    from arnp_pyro.data.simulator import SimConfig

    base = dict(seed=3, drift_max=1.0, p_abort=0.0, p_two_phase=0.0, asymmetry_sigma=0.0)
    old, new = SimConfig(**base), SimConfig(**base, smooth_start=True)
    spikes = {False: [], True: []}
    for i, wa, wb in _same_until_the_move(old, new, 30, window_only=True):
        s, e = wa.start_step, wa.ego
        for smooth, w in ((False, wa), (True, wb)):
            v = np.diff(w.x[:, e]) / 0.1  # [steps - 1] lateral speed
            spikes[smooth].append(np.abs(np.diff(v[s - 3 : s + 3])).max() / 0.1)
        # both end at the target lane's centre (+ the end offset), up to 0.3 of the weaving
        assert abs(wb.x[-1, e] - wa.x[-1, e]) < 0.1, (i, wa.x[-1, e], wb.x[-1, e])
    assert len(spikes[True]) >= 8
    assert max(spikes[True]) < 1.0, spikes[True]  # a drift of 1 m in 2 s alone reaches 1.4
    assert max(spikes[False]) > 2.0, spikes[False]


def test_abandoned_changes_stop_part_way_and_leave_the_rest_alone():
    """``p_abandon`` gives up some changes part-way, by draws of their own: every world is the
    one without it up to the move's start, and throughout where the change is not given up. A
    given-up change goes at most ``abandon_max`` of the way, never crosses into the target lane,
    has its t = 0 half-way to where it stops, and comes back to where it started when it goes
    back; its net shift is under half a lane (``stats.shift_class``)."""
    from arnp_pyro.data.simulator import SimConfig

    base = dict(seed=6, keep_fraction=0.0, p_abort=0.0, weave_sd_median=0.0)
    ca = SimConfig(**base)
    cb = SimConfig(**base, p_abandon=0.6, abandon_min=0.2, abandon_max=0.4)
    given_up = back = 0
    for i, wa, wb in _same_until_the_move(ca, cb, 24):
        s, e = wa.start_step, wa.ego
        if not wb.info["abandoned"]:
            np.testing.assert_array_equal(wa.x, wb.x)
            assert wb.crossing_step == wa.crossing_step
            continue
        given_up += 1
        sign = -1 if wb.kind == "left" else 1
        along = sign * (wb.x[:, e] - wb.x[s, e])  # [steps] towards the target lane
        way = sign * (wa.x[-1, e] - wa.x[s, e])  # the whole change's way from the same start
        assert along.max() <= 0.4 * way + 1e-6, (i, along.max(), way)
        assert (wb.lane_ids()[:, e] == wb.lane_a).all()  # never in the target lane
        stop = along[s : wb.crossing_step + 200].max()
        assert abs(along[wb.crossing_step] - 0.5 * stop) < 0.05 * stop + 0.02
        if abs(along[-1]) < 0.05 * stop:  # went back
            back += 1
        else:
            assert abs(along[-1] - stop) < 1e-6  # held where it stopped
    assert given_up >= 4 and 0 < back < given_up, (given_up, back)
    with pytest.raises(ValueError, match="p_abandon"):
        SimConfig(p_abandon=1.5)
    with pytest.raises(ValueError, match="abandon_min"):
        SimConfig(abandon_min=0.6, abandon_max=0.5)


def test_progress_rate_varies_the_pace_of_the_move_alone():
    """``progress_rate_sd`` runs each change on its own clock: the lateral speed profile of a
    change gets more ups and downs, its median pace stays, and every other draw of the scenario
    stays what it was (the clock has its own random stream), so keeps are unchanged. (A change
    may still land on another attempt, where the new pace no longer fits the window.)"""
    over = dict(n_scenarios=16, seed=8, p_abort=0.0, p_two_phase=0.0, asymmetry_sigma=0.0,
                weave_sd_median=0.0)  # fmt: skip
    a, b = simulate(**over), simulate(**over, progress_rate_sd=0.6, progress_rate_tau_s=1.0)
    assert list(a.scenarios["kind"]) == list(b.scenarios["kind"])
    keeps = a.scenarios.loc[a.scenarios["kind"] == "keep", "scenario_id"]
    assert len(keeps)
    ka, kb = (s.tracks[s.tracks["scenario_id"].isin(keeps)] for s in (a, b))
    pd.testing.assert_frame_equal(ka, kb)

    def turns(s):  # sign changes of the ego's lateral acceleration within -3..+3 s of changes
        e = s.ego[(s.ego["t"].abs() <= 3.0)]
        e = e[~e["scenario_id"].isin(keeps)]
        return np.mean([
            (np.diff(np.sign(np.diff(g["vx"].to_numpy()))) != 0).sum()
            for _, g in e.groupby("scenario_id")
        ])  # fmt: skip

    assert turns(a) <= 2.0 < 4.0 < turns(b)
    pa, pb = (summarise(*lane_change_samples(s))["shift_duration_10_90"]["p50"] for s in (a, b))
    assert abs(pb - pa) < 0.25 * pa
    for bad in (dict(progress_rate_sd=-0.1), dict(progress_rate_tau_s=0.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            simulate(n_scenarios=1, **bad)


def _reference_worlds(cfg, window_only: bool):
    """Each scenario simulated alone, attempt after attempt (:func:`simulate_world`)."""
    from arnp_pyro.data.simulator import simulate_world

    out, rejected = [], 0
    for i in range(cfg.n_scenarios):
        for attempt in range(50):
            w = simulate_world(cfg, i, attempt, window_only)
            if w is not None:
                break
            rejected += 1
        out.append(w)
    return out, rejected


@pytest.mark.parametrize(
    "kw, window_only",
    [
        ({}, True),
        ({}, False),
        (
            {
                "progress_rate_sd": 0.5,
                "finish_ratio_sd": 0.3,
                "settle_sd": 0.3,
                "p_abandon": 0.3,
                "smooth_start": True,
                "settle_start": "move",
                "p_abort": 0.4,
            },
            True,
        ),  # fmt: skip
        ({"regime": "us101", "noise": True}, True),
    ],
)
def test_batched_worlds_are_the_reference_worlds(kw, window_only):
    """Worlds advanced together in arrays (any batch size, rejected attempts retried in later
    batches) are, value for value, the worlds simulated one by one."""
    from arnp_pyro.data import SimConfig
    from arnp_pyro.data.simulator import simulate_worlds

    cfg = SimConfig(n_scenarios=10, seed=3, **kw)
    ref, rej = _reference_worlds(cfg, window_only)
    assert rej > 0  # the retry path is exercised
    # 1: one world at a time; 4: never an attempt ahead of need; 64: ahead of need once fewer
    # than 8 run; 256: ahead of need from the start (worlds join at every step)
    for batch in (1, 4, 64, 256):
        got, r = simulate_worlds(cfg, window_only=window_only, batch=batch)
        assert r == rej
        for (sid, g), w in zip(got, ref, strict=True):
            for name in ("x", "y", "v", "a"):
                assert np.array_equal(getattr(g, name), getattr(w, name)), (batch, sid, name)
            assert (g.kind, g.crossing_step, g.start_step, g.duration, g.info) == (
                w.kind, w.crossing_step, w.start_step, w.duration, w.info)  # fmt: skip


def test_the_egos_target_gaps_of_worlds_together_are_each_worlds_own():
    """The batch's gaps to the ego in its target lane (leader, follower, the follower's leader),
    of every deciding world at once, are those of each world alone, ties included: a vehicle
    level with the ego (the follower's leader then), two level with each other."""
    from arnp_pyro.data import SimConfig
    from arnp_pyro.data.simulator.batch import _Batch
    from arnp_pyro.data.simulator.decisions import _gaps_to_ego
    from arnp_pyro.data.simulator.world import draw_attempt as _draw_attempt

    cfg = SimConfig(n_scenarios=6, seed=2, keep_fraction=0.0)
    ats = [_draw_attempt(cfg, i, 0) for i in range(6)]
    batch = _Batch(ats)
    y, v = batch.y.copy(), batch.v.copy()
    for w in (1, 4):  # a target-lane vehicle level with the ego, in two worlds
        tgt = batch.off[w] + np.flatnonzero(ats[w].in_target)
        y[tgt[3]] = y[batch.ego[w]]
    # two level with each other as the nearest (the follower's in world 2, the leader's in
    # world 0): the first of them is the one (a platoon's indices run front to back)
    for w, which in ((2, 1), (0, 0)):  # (leader, follower)
        sl = slice(batch.off[w], batch.off[w + 1])
        near = _gaps_to_ego(ats[w].fl, y[sl], v[sl], np.flatnonzero(ats[w].in_target))
        near = near[which][0]
        assert near > 0
        y[batch.off[w] + near + (1 if which == 1 else -1)] = y[batch.off[w] + near]
    dec = np.array([0, 1, 2, 4, 5])
    got = batch._target_gaps(dec, y, v)
    for d, w in enumerate(dec):
        sl = slice(batch.off[w], batch.off[w + 1])
        members = np.flatnonzero(ats[w].in_target)
        lead, foll = _gaps_to_ego(ats[w].fl, y[sl], v[sl], members)
        above = members[y[sl][members] > y[sl][foll[0]]]  # the follower's leader, by its rule
        want = (*lead, *foll, above[np.argmin(y[sl][above])] if len(above) else -1)
        for name, g, x in zip(("lead", "gap", "dv", "foll", "gap", "foll's lead"), got, want,
                              strict=True):  # fmt: skip
            local = g[d] - batch.off[w] if name in ("lead", "foll", "foll's lead") else g[d]
            assert local == x or (g[d] == -1 == x), (w, name, local, x)
    lead, foll, jf = got[0], got[3], got[5]
    assert jf[1] != lead[1] and jf[3] != lead[3]  # the level vehicle, not the ego's leader
    assert (jf[[0, 2, 4]] == lead[[0, 2, 4]]).all() and (foll >= 0).all()
    assert y[foll[2]] == y[foll[2] + 1] and y[lead[0]] == y[lead[0] + 1]  # the ties, first


def test_the_stream_of_seed_0_stays_what_it_was():
    """Seed 0's first scenarios are what the simulator gave before its decisions were batched
    (2026-12-24, at da2fcd2): the egos at their crossings, the other vehicles' sums, the kinds
    and the rejected attempts (a change of the draws' order or of the model fails this), and a
    hash of 40 scenarios' tracks rounded to 1e-6 m (a platform whose libm differs in the last
    bit can only fail it where that flips a decision)."""
    s = simulate(n_scenarios=4, seed=0)
    t = s.tracks
    ego = t[t.is_ego & (t.t == 0.0)][["x", "y", "vy"]].to_numpy()
    want_ego = [[7.285815819, 260.137556693, 5.173658754],
                [7.243441465, 342.035247273, 5.959626728],
                [5.513896273, 274.766497718, 7.452595738],
                [14.69081447, 265.900071412, 3.575042843]]  # fmt: skip
    np.testing.assert_allclose(ego, want_ego, rtol=1e-9)
    others = t[~t.is_ego].groupby("scenario_id")[["x", "y"]].sum().to_numpy()
    want_others = [[51482.692401, 1219229.05537], [51530.640175, 1722921.093984],
                   [30916.496567, 1407808.812659], [72107.352715, 1547058.161153]]  # fmt: skip
    np.testing.assert_allclose(others, want_others, rtol=1e-9)
    assert s.scenarios["kind"].tolist() == ["left", "left", "keep", "right"]
    assert s.meta["rejected_attempts"] == 3
    # every position and lateral speed of 40 scenarios (aborted attempts, 4 assertive
    # followers among them), to a micrometre: what the decisions did, whatever the last bit
    s = simulate(n_scenarios=40, seed=1, p_abort=0.4)
    values = np.round(s.tracks[["x", "y", "vy"]].to_numpy(), 6) + 0.0  # (+ 0.0: no -0.0)
    assert hashlib.sha256(values.tobytes()).hexdigest()[:20] == "971e5b7d4b34b56161cd"
    assert s.meta["rejected_attempts"] == 39 and s.scenarios["aborted_attempt"].sum() == 15


def test_workers_simulate_the_same_set():
    from arnp_pyro.data import simulate

    one = simulate(n_scenarios=9, seed=4)
    two = simulate(n_scenarios=9, seed=4, workers=2)
    pd.testing.assert_frame_equal(one.tracks, two.tracks, check_exact=True)
    pd.testing.assert_frame_equal(one.scenarios, two.scenarios, check_exact=True)
    assert one.meta == two.meta
    # simulated a few scenarios at a time (the worlds of each chunk dropped): the same rows
    from arnp_pyro.data.simulator import SimConfig
    from arnp_pyro.data.simulator.run import _simulate_part

    cfg = SimConfig(n_scenarios=9, seed=4)
    whole, small = _simulate_part(cfg, range(9)), _simulate_part(cfg, range(9), chunk=4)
    assert whole[1] == small[1] and whole[2] == small[2] == one.meta["rejected_attempts"]
    for c, v in whole[0].items():
        assert np.array_equal(np.concatenate(v), np.concatenate(small[0][c])), c
    with pytest.raises(ValueError, match="workers"):
        simulate(n_scenarios=2, workers=0)


def test_simulated_into_a_folder_part_by_part_is_the_set_saved_whole(tmp_path):
    """simulate_to (bounded memory: each part written as it is made, here or in workers) gives
    the set simulate gives, saved; the split named where asked."""
    from arnp_pyro.data import ScenarioSet, simulate
    from arnp_pyro.data.simulator import simulate_to

    whole = simulate(n_scenarios=9, seed=4)
    whole.save(tmp_path / "whole")
    want = ScenarioSet.load(tmp_path / "whole")
    for name, kw in (("one", {"part": 4}), ("two", {"part": 2, "workers": 2})):
        f = simulate_to(tmp_path / name, n_scenarios=9, seed=4, **kw)
        got = ScenarioSet.load(f.path)
        pd.testing.assert_frame_equal(got.tracks, want.tracks, check_exact=True)
        pd.testing.assert_frame_equal(got.scenarios, want.scenarios, check_exact=True)
        assert got.meta == want.meta, name
    f = simulate_to(tmp_path / "val", n_scenarios=3, seed=4, split="val")
    assert (f.scenarios["split"] == "val").all()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one", "two", "val", "whole"]
