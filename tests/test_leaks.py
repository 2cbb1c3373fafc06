"""Counterfactual leak tests: change only what happens after t0 in the *raw tracks* (before any
role is assigned) and check that the inputs of the forecast at t0 do not move.

* ``causal``: the ego changes left, keeps its lane or changes right after t0, and brakes or
  accelerates, with the neighbours identical: ``xc``, ``yc`` and ``xt`` must be identical.
* ``paper``: the same for futures of the same lane change (timing, braking); ``xt`` may differ
  only through the neighbours' own tracks, so moving a neighbour after t0 moves ``xt`` but not
  ``xc``. (Left against right is not a counterfactual here: the protocol conditions on the
  target lane, the paper's setting.)

Each for both sources, the simulator's tracks and the raw NGSIM reader; and the role rules of
version 1 (roles re-assigned at every frame from where the ego is then, target-lane roles in
``causal``) are shown to fail the same tests.
"""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from ngsim_fixtures import render_worlds_ngsim, write_ngsim_raw

from arnp_pyro.data import ScenarioSet, TaskConfig, TaskSet, read_ngsim, simulate
from arnp_pyro.data.readers.ngsim_rows import FT
from arnp_pyro.data.schema import causal_diff
from arnp_pyro.data.simulator import LANE_WIDTH, SimConfig, simulate_worlds
from arnp_pyro.data.tasks import FEATURE_NAMES

T0 = -2.0
SHIFT = {"left": -LANE_WIDTH, "keep": 0.0, "right": LANE_WIDTH}


def _q(tau):
    tau = np.clip(tau, 0, 1)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def _future(tau, x0, y0, v0, side, accel, move_s=4.0):
    """Ego positions ``tau`` seconds after t0: a move to ``side`` and a constant acceleration
    for 4 s, then constant speed."""
    x = x0 + SHIFT[side] * _q(tau / move_s)
    ta = np.minimum(tau, 4.0)
    y = y0 + v0 * ta + 0.5 * accel * ta**2 + (v0 + accel * 4.0) * (tau - ta)
    return x, y


class LegacyRoles(TaskSet):
    """Version 1's rule: the lane-change roles (target lane) re-assigned at every frame from
    the ego's position at that frame; ``causal`` masked them after t0 but kept the target lane."""

    def slot_agents(self, m, k0, win):
        return self.tensors.paper_t[m[:, None, None], win]


# ---------------------------------------------------------------------------------- simulator
@pytest.fixture(scope="module")
def sim_changes():
    """Left changes from a middle lane (so that left, keep and right are all possible)."""
    s = simulate(n_scenarios=16, seed=3)
    sc = s.scenarios
    ok = (sc["kind"] == "left") & (sc["origin_lane"] >= 2) & (sc["origin_lane"] < sc["n_lanes"])
    return [s.subset([sid]) for sid in sc.loc[ok, "scenario_id"]]


@pytest.fixture(scope="module")
def sim_base(sim_changes):
    return sim_changes[0]


def sim_variant(base: ScenarioSet, side: str, accel: float, move_s: float = 4.0):
    tr = base.tracks.copy()
    sc = base.scenarios.copy()
    ego = tr["is_ego"].to_numpy()
    t = tr["t"].to_numpy()
    after = ego & (t > T0 + 1e-9)
    e0 = tr[ego & (np.abs(t - T0) < 1e-9)].iloc[0]
    accel = -e0.vy / 4.0 if accel == "stop" else accel  # a stop within 4 s
    x, y = _future(t[after] - T0, e0.x, e0.y, e0.vy, side, accel, move_s)
    tr.loc[after, "x"], tr.loc[after, "y"] = x, y
    e = tr.index[ego]  # the ego's rows, in frame order
    tr.loc[e, "vx"] = causal_diff(tr.loc[e, "x"].to_numpy())
    tr.loc[e, "vy"] = causal_diff(tr.loc[e, "y"].to_numpy())
    tr.loc[e, "ax"] = causal_diff(tr.loc[e, "vx"].to_numpy())
    tr.loc[e, "ay"] = causal_diff(tr.loc[e, "vy"].to_numpy())
    tr.loc[e, "lane_id"] = (np.floor(tr.loc[e, "x"].to_numpy() / LANE_WIDTH) + 1).astype(int)
    sc["kind"] = side
    sc["target_lane"] = sc["origin_lane"] + {"left": -1, "keep": 0, "right": 1}[side]
    return ScenarioSet(tr, sc)


def _inputs(sset, protocol, cls=TaskSet, frame=None, **task):
    ts = cls(sset, TaskConfig(protocol=protocol, **task))
    sid = sset.scenarios["scenario_id"].iloc[0] if frame is None else frame[0]
    if frame is None:
        m = 0
        k0 = int(np.flatnonzero(np.abs(ts.tensors.t[0] - T0) < 1e-6)[0])
    else:
        m, k0 = ts.pair_at(sid, frame[1])
    return ts.batch([(m, k0)])


def _same(a, b, fields=("xc", "yc", "xt")):
    return {f: torch.equal(getattr(a, f), getattr(b, f)) for f in fields}


SIDES_ACCELS = [(s, a) for s in ("left", "keep", "right") for a in (-1.0, 1.0)]


def test_causal_inputs_ignore_the_ego_future_simulator(sim_base):
    batches = [_inputs(sim_variant(sim_base, s, a), "causal") for s, a in SIDES_ACCELS]
    ref = batches[0]
    for (s, a), b in zip(SIDES_ACCELS[1:], batches[1:], strict=True):
        assert all(_same(ref, b).values()), (s, a, _same(ref, b))
        assert not torch.equal(ref.yt, b.yt)  # the futures really differ
    assert ref.mask_c.all() and ref.mask_t.all()


def _neighbours_moved(base: ScenarioSet, dy: float = 7.0) -> ScenarioSet:
    """``base`` with every other vehicle 7 m further along the road at every frame."""
    tr = base.tracks.copy()
    tr.loc[~tr["is_ego"], "y"] += dy
    return ScenarioSet(tr, base.scenarios.copy())


class _EgoProtocolKeepsNeighbours(TaskSet):
    """A mutant: ``causal-ego`` built like ``causal``, the other vehicles left in."""

    def __init__(self, sset, config=None):
        super().__init__(sset, replace(config, protocol="causal"))


@pytest.mark.parametrize("cls", [TaskSet, _EgoProtocolKeepsNeighbours])
def test_causal_ego_inputs_ignore_the_neighbours_and_the_ego_future(sim_base, cls):
    """``causal-ego`` (the task builder's protocol, not a copy of the data made by each job):
    neither the other vehicles nor the ego's future after t0 move its inputs, while the
    neighbours do move ``causal``'s; the mutant that keeps the neighbours fails."""
    moved = _neighbours_moved(sim_base)
    with_nb = [_inputs(x, "causal") for x in (sim_base, moved)]
    assert not torch.equal(with_nb[0].xc, with_nb[1].xc)  # the change reaches causal's inputs
    ego = [_inputs(x, "causal-ego", cls=cls) for x in (sim_base, moved)]
    same = all(_same(*ego).values())
    assert same == (cls is TaskSet)
    if cls is TaskSet:
        alone = _inputs(sim_base.ego_only(), "causal")
        assert all(_same(ego[0], alone).values())  # the ego alone, as causal sees it
        futures = [_inputs(sim_variant(sim_base, s, a), "causal-ego") for s, a in SIDES_ACCELS]
        for (s, a), b in zip(SIDES_ACCELS[1:], futures[1:], strict=True):
            assert all(_same(futures[0], b).values()), (s, a)
            assert not torch.equal(futures[0].yt, b.yt)  # the futures really differ


class _FutureSpeedFrame(TaskSet):
    """A mutant: the moving frame at the ego's mean speed over the horizon (after t0)."""

    def batch(self, pairs, with_targets=True):
        b = super().batch(pairs, with_targets)
        v = b.yt[:, -1, 1] / b.lead[:, -1]  # [B] m/s, from the future
        return replace(b, frame_v=torch.stack([torch.zeros_like(v), v], -1))


@pytest.mark.parametrize("cls", [TaskSet, _FutureSpeedFrame])
def test_moving_frame_inputs_ignore_the_ego_future(sim_base, cls):
    """What the model sees in the moving frame (normalised inputs, context outputs, frame
    speed) is the same for every future of the ego; the mutant that takes the frame's speed
    from after t0 is caught."""
    from arnp_pyro.data import Normalizer

    norm = Normalizer.fit(TaskSet(sim_base, TaskConfig(moving_frame=True)))
    seen = []
    for s, a in SIDES_ACCELS:
        b = _inputs(sim_variant(sim_base, s, a), "causal", cls, moving_frame=True)
        seen.append((norm.transform(b), b))
    ref, ref_raw = seen[0]
    same = [
        torch.equal(ref.xc, n.xc) and torch.equal(ref.xt, n.xt) and torch.equal(ref.yc, n.yc)
        and torch.equal(ref_raw.frame_v, b.frame_v)
        for n, b in seen[1:]
    ]  # fmt: skip
    assert all(same) == (cls is TaskSet), same


def test_paper_inputs_ignore_the_ego_future_simulator(sim_base):
    variants = [("left", -1.0, 4.0), ("left", 1.0, 4.0), ("left", 0.0, 2.5), ("left", 0.0, 7.0)]
    batches = [_inputs(sim_variant(sim_base, s, a, d), "paper") for s, a, d in variants]
    for v, b in zip(variants[1:], batches[1:], strict=True):
        assert all(_same(batches[0], b).values()), (v, _same(batches[0], b))
        assert not torch.equal(batches[0].yt, b.yt)


def test_neighbour_future_moves_paper_targets_only(sim_base):
    ts = TaskSet(sim_base, TaskConfig(protocol="paper"))
    k0 = int(np.flatnonzero(np.abs(ts.tensors.t[0] - T0) < 1e-6)[0])
    chosen = ts.tensors.paper_t[0, k0]
    g = int(chosen[chosen < ts.tensors.n_agents][0])  # a vehicle the paper protocol follows
    # find that vehicle's agent id: the one whose tracks match its state at t0
    tr = sim_base.tracks
    at = tr[(np.abs(tr["t"] - T0) < 1e-9) & ~tr["is_ego"]]
    y_g = float(ts.tensors.agents_t[g, k0, 1])
    aid = int(at.loc[(at["y"] - y_g).abs().idxmin(), "agent_id"])
    moved = tr.copy()
    m = (moved["agent_id"] == aid) & ~moved["is_ego"] & (moved["t"] > T0 + 1e-9)
    moved.loc[m, "y"] += 30.0
    moved_set = ScenarioSet(moved, sim_base.scenarios)
    a, b = _inputs(sim_base, "paper"), _inputs(moved_set, "paper")
    assert _same(a, b) == {"xc": True, "yc": True, "xt": False}
    a, b = _inputs(sim_base, "causal"), _inputs(moved_set, "causal")
    assert all(_same(a, b).values())


def test_version_1_role_rules_fail_the_counterfactual_tests(sim_changes):
    # causal with target-lane roles: left / keep / right differ before t0 already
    base = sim_changes[0]
    b = {s: _inputs(sim_variant(base, s, 0.0), "causal", LegacyRoles) for s in SHIFT}
    assert not torch.equal(b["left"].xc, b["right"].xc)
    assert not torch.equal(b["left"].xc, b["keep"].xc)
    # paper with roles re-assigned from the ego's later positions: where the ego is after t0
    # (a stop against an acceleration) changes which vehicles fill the target windows; the
    # current rule gives identical inputs for every one of these scenarios
    leaked = 0
    for base in sim_changes:
        stop, go = (sim_variant(base, "left", a) for a in ("stop", 2.0))
        assert all(_same(_inputs(stop, "paper"), _inputs(go, "paper")).values())
        old = _same(_inputs(stop, "paper", LegacyRoles), _inputs(go, "paper", LegacyRoles))
        assert old["xc"] and old["yc"]
        leaked += not old["xt"]
    assert leaked >= 1, "the old rule should have leaked the ego's future somewhere"


# ---------------------------------------------------------------------------------- raw NGSIM
@pytest.fixture(scope="module")
def ngsim_world():
    cfg = SimConfig(n_scenarios=12, seed=5)
    worlds, _ = simulate_worlds(cfg)
    for i, (sid, w) in enumerate(worlds):
        # a change between middle lanes, with a lane-keeping window of the reader (reference
        # frames every 20 s from 20 s into the track, +-10 s) covering t0 with 4 s of history
        k = w.crossing_step + int(round(T0 * 10))
        if w.kind != "keep" and 2 <= w.lane_a < w.n_lanes and (140 <= k <= 300 or 340 <= k <= 500):
            return [(sid, w)], cfg, i
    pytest.fail("no suitable simulated world")


def ngsim_variant(ngsim_world, tmp_path, side, accel):
    worlds, cfg, _ = ngsim_world
    raw = render_worlds_ngsim(worlds, cfg)
    w = worlds[0][1]
    vid = 1 + w.ego
    f0 = 1 + w.crossing_step + int(round(T0 * 10))  # rendered frames start at 1
    e = raw["Vehicle_ID"] == vid
    after = e & (raw["Frame_ID"] > f0)
    r0 = raw[e & (raw["Frame_ID"] == f0)].iloc[0]
    tau = (raw.loc[after, "Frame_ID"].to_numpy() - f0) * 0.1
    x, y = _future(
        tau, r0.Local_X * FT, r0.Local_Y * FT, w.v[w.crossing_step - 20, w.ego], side, accel
    )
    raw.loc[after, "Local_X"] = x / FT
    raw.loc[after, "Local_Y"] = y / FT
    raw.loc[after, "Lane_ID"] = (np.floor(x / LANE_WIDTH) + 1).astype(int)
    path = tmp_path / f"trajectories-{side}-{accel:+.0f}.txt"
    write_ngsim_raw(raw, path)
    got, _ = read_ngsim(path, site="i80", keeps_per_change=None)
    sc = got.scenarios
    mine = sc[(sc["ego_vehicle_id"] == vid) & (sc["kind"] == side)]
    assert len(mine), (side, sc[sc["ego_vehicle_id"] == vid])
    for sid in mine["scenario_id"]:
        fr = got.tracks[(got.tracks["scenario_id"] == sid) & got.tracks["is_ego"]]["frame"]
        if fr.min() <= f0 - 40 and fr.max() > f0:
            return got, (sid, f0)
    pytest.fail(f"no {side} scenario of vehicle {vid} covers frame {f0}")


@pytest.mark.parametrize("protocol", ["causal", "paper"])
def test_inputs_ignore_the_ego_future_raw_ngsim(ngsim_world, tmp_path, protocol):
    kind = ngsim_world[0][0][1].kind  # paper compares futures of the world's own change
    cases = SIDES_ACCELS if protocol == "causal" else [(kind, -1.0), (kind, 1.0)]
    batches = []
    for s, a in cases:
        got, where = ngsim_variant(ngsim_world, tmp_path, s, a)
        batches.append(_inputs(got, protocol, frame=where))
    for c, b in zip(cases[1:], batches[1:], strict=True):
        assert all(_same(batches[0], b).values()), (c, _same(batches[0], b))
        assert not torch.equal(batches[0].yt[batches[0].mask_t], b.yt[b.mask_t])
    assert batches[0].mask_c.all()
    present = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith("_present")][:-1]
    assert batches[0].xc[..., present].sum() > 0  # neighbours are seen: the test has teeth


def test_ngsim_reader_smoothing_is_causal(ngsim_world, tmp_path):
    """The state of a frame comes from raw frames up to it: editing later raw rows of one
    vehicle changes none of its earlier states."""
    worlds, cfg, _ = ngsim_world
    raw = render_worlds_ngsim(worlds, cfg)
    write_ngsim_raw(raw, tmp_path / "a.txt")
    vid = 1 + worlds[0][1].ego
    f0 = 1 + worlds[0][1].crossing_step - 20
    edited = raw.copy()
    m = (edited["Vehicle_ID"] == vid) & (edited["Frame_ID"] > f0)
    edited.loc[m, "Local_Y"] += 5.0 / FT
    write_ngsim_raw(edited, tmp_path / "b.txt")
    a, _ = read_ngsim(tmp_path / "a.txt", site="i80", keep_windows=False)
    b, _ = read_ngsim(tmp_path / "b.txt", site="i80", keep_windows=False)
    cols = ["x", "y", "vx", "vy", "ax", "ay"]

    def upto(s):
        t = s.tracks
        e = t[(t["agent_id"] == vid) & t["is_ego"] & (t["frame"] <= f0)]
        return e.sort_values("frame")[cols].reset_index(drop=True)

    pd.testing.assert_frame_equal(upto(a), upto(b))


# ------------------------------------------------------------------ the scenario's cut (padding)
def _crossing_moved(base: ScenarioSet, frames: int = 5) -> ScenarioSet:
    """The same world with only its crossing annotated ``frames`` later (0.5 s): the scenario,
    cut from 10 s before the crossing, starts that much later, and every ``t`` is smaller."""
    tr = base.tracks
    tr = tr[tr["frame"] >= tr["frame"].min() + frames].copy()
    tr["t"] = np.round(tr["t"] - frames * 0.1, 6)
    return ScenarioSet(tr, base.scenarios.copy())


class _PaddedTaskSet(TaskSet):
    """A mutant: t0 from the first full history on, its first windows padded (the old start)."""

    def first_t0_index(self) -> int:
        return self.config.n_context - 1


@pytest.mark.parametrize("cls", [TaskSet, _PaddedTaskSet])
def test_inputs_ignore_where_the_scenario_was_cut(sim_base, cls):
    """Moving only the crossing annotation (so the scenario's start) changes no input at any
    t0 both sets have, down to the earliest one used, in training and in evaluation. The
    mutant that pads the first windows fails at the moved set's earliest t0s."""
    cfg = TaskConfig(protocol="causal")
    a, b = cls(sim_base, cfg), cls(_crossing_moved(sim_base), cfg)
    sid = sim_base.scenarios["scenario_id"].iloc[0]
    frames = {int(b.tensors.frame[0, k]) for _, k in b.train_pairs + b.eval_pairs}
    earliest = int(b.tensors.frame[0, b.train_pairs[0][1]])
    assert earliest in frames and int(b.tensors.frame[0, b.eval_pairs[0][1]]) in frames
    differ = []
    for f in sorted(frames):
        ba, bb = a.batch([a.pair_at(sid, f)]), b.batch([b.pair_at(sid, f)])
        if not all(_same(ba, bb).values()):
            differ.append(f)
    if cls is _PaddedTaskSet:
        assert earliest in differ  # the padding tells where the scenario starts
        return
    assert differ == []
    assert earliest == int(a.tensors.frame[0, a.train_pairs[0][1]]) + 5  # its start moved
