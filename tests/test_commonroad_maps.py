"""The CommonRoad reader on real-map features, on files written here with ``commonroad-io``:
other frame rates (resampled causally), two carriageways, a lane that ends, a lane segment
without adjacency links, windows of one recording stitched by vehicle id, and orientations
measured in another projection than the positions."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("commonroad")

from commonroad_fixtures import Road, change_x, const, line, write_scenario  # noqa: E402

from arnp_pyro.data.readers.commonroad import read_commonroad  # noqa: E402
from arnp_pyro.data.readers.commonroad_tracks import resample_causal  # noqa: E402

W = 3.5


def _linear(t, rec, dt_out=0.1):
    """A mutant: linear interpolation between recorded states (reads the next one)."""
    frames = np.arange(int(np.ceil(t[0] / dt_out - 1e-6)), int(np.floor(t[-1] / dt_out + 1e-6)) + 1)
    return frames, {k: np.interp(frames * dt_out, t, rec[k]) for k in rec}


@pytest.mark.parametrize("fn", [resample_causal, _linear])
def test_resampling_to_the_project_frames_is_causal(fn):
    """A recorded state after T moves no resampled frame at or before T; frames on recorded
    instants are those states. The linear interpolation, which reads the next state, fails."""
    t = np.arange(0, 30) * 0.2  # 5 Hz
    rec = {
        "px": 3.0 * t + 0.1 * t**2,
        "py": np.sin(t),
        "theta": np.full_like(t, 0.1),
        "v": 3.0 + 0.2 * t,
        "acc": np.full_like(t, 0.2),
    }
    later = {k: v.copy() for k, v in rec.items()}
    T = 2.1  # a frame between two recorded states
    for k in later:
        later[k][t > T + 1e-9] += 1.0
    f1, a = fn(t, rec)
    f2, b = fn(t, later)
    assert np.array_equal(f1, f2) and f1[0] == 0 and f1[-1] == 58
    upto = f1 * 0.1 <= T + 1e-9
    same = all(np.array_equal(a[k][upto], b[k][upto]) for k in rec)
    assert same == (fn is resample_causal)
    if fn is resample_causal:
        on = f1 % 2 == 0  # recorded instants
        assert np.allclose(a["px"][on], rec["px"]) and np.allclose(a["v"][on], rec["v"])
        assert not np.allclose(a["px"][upto], b["px"][upto] + 1.0)  # nothing moved before T


def _scenario(sset, vid):
    sc = sset.scenarios
    return sc[sc["ego_vehicle_id"] == vid].iloc[0]


def test_two_carriageways_are_kept_apart(tmp_path):
    """A vehicle on the other carriageway, beside the ego, is no neighbour of it; it is an ego
    of its own carriageway, its lanes numbered from that carriageway's left and its road
    coordinate growing the way it drives."""
    road = Road(n_lanes=2, opposite=2, length=300.0)
    cars = [
        {"id": 1, "steps": np.arange(0, 101), "x": const(0.5 * W), "y": line(60.0, 15.0)},
        {"id": 2, "steps": np.arange(0, 101), "x": const(1.5 * W), "y": line(70.0, 15.0)},
        {"id": 3, "steps": np.arange(0, 101), "x": const(-2.0 - 0.5 * W), "y": line(220.0, -15.0)},
    ]  # fmt: skip
    sset, rep = read_commonroad(write_scenario(tmp_path / "two.xml", road, cars), split_seed=None)
    assert set(rep.lanes) == {"DEU_Test-1_1_T-1", "DEU_Test-1_1_T-1-opposite"}
    ego = _scenario(sset, 1)
    agents = set(sset.tracks.loc[sset.tracks["scenario_id"] == ego["scenario_id"], "agent_id"])
    assert agents == {1, 2}  # not vehicle 3, 2 m across the median from lane 1
    other = _scenario(sset, 3)
    assert {other["map"], ego["map"]} == {"DEU_Test-1", "DEU_Test-1-opposite"}
    assert other["origin_lane"] == 1
    tr = sset.tracks[(sset.tracks["scenario_id"] == other["scenario_id"]) & sset.tracks["is_ego"]]
    assert np.allclose(tr["vy"], 15.0, atol=0.05) and np.all(np.diff(tr["y"]) > 0)
    assert np.allclose(tr["x"], 0.5 * W, atol=0.05)  # the middle of its lane 1


def test_a_lane_that_ends_and_a_segment_without_links(tmp_path):
    """A merge from a lane that ends is a change to the next lane; a lane segment written
    without adjacency links (MONA's maps have them) stays part of its lane, not a ramp."""
    road = Road(n_lanes=3, length=400.0, ends={3: 2}, lone_segment=2)
    cars = [  # 3 -> 2 before lane 3 ends at y = 200; a keep of lane 2 through segment 3
        {"id": 1, "steps": np.arange(0, 101), "x": change_x(2.5 * W, 1.5 * W, 5.0),
         "y": line(40.0, 20.0)},
        {"id": 2, "steps": np.arange(0, 121), "x": const(1.5 * W), "y": line(20.0, 20.0)},
    ]  # fmt: skip
    sset, rep = read_commonroad(write_scenario(tmp_path / "ends.xml", road, cars), split_seed=None)
    merge, keep = _scenario(sset, 1), _scenario(sset, 2)
    assert (merge["kind"], merge["origin_lane"], merge["target_lane"]) == ("left", 3, 2)
    assert (keep["kind"], keep["origin_lane"]) == ("keep", 2)
    assert merge["merge"] and not keep["merge"] and rep.merges == 1  # out of a lane that ends
    assert rep.lanes["DEU_Test-1_1_T-1"]["ramp"] == []


def _windows(tmp_path, turn=0.0):
    """Two consecutive 8 s windows at 5 Hz of one recording (ids persist): the ego changes
    from lane 2 to lane 1 across the boundary, a vehicle keeps lane 3 throughout."""
    road = Road(n_lanes=3, length=400.0)
    cars = [
        {"id": 1, "x": change_x(1.5 * W, 0.5 * W, 8.0, duration=3.0), "y": line(20.0, 20.0)},
        {"id": 2, "x": const(2.5 * W), "y": line(40.0, 19.0)},
    ]
    folder = tmp_path / "rec"
    folder.mkdir()
    for first, name in ((0, "DEU_Test-1_1_T-39"), (40, "DEU_Test-1_40_T-79")):
        vs = [dict(c, steps=np.arange(0, 40)) for c in cars]
        write_scenario(folder / f"{name}.xml", road, vs, name, dt=0.2, t0_step=first, turn=turn)
    return folder, road


def test_windows_of_a_recording_are_stitched_at_the_project_rate(tmp_path):
    folder, road = _windows(tmp_path)
    sset, rep = read_commonroad(folder, split_seed=None)
    assert rep.files == 2 and rep.stitched_windows == 2 and rep.vehicles == 2
    ego = _scenario(sset, 1)
    assert ego["kind"] == "left"
    tr = sset.tracks[(sset.tracks["scenario_id"] == ego["scenario_id"]) & sset.tracks["is_ego"]]
    assert len(tr) == 159 and np.all(np.diff(tr["frame"]) == 1)  # 0 .. 15.8 s at 0.1 s
    on = tr["frame"].to_numpy() % 2 == 0  # recorded instants: the true front centre
    t = tr["frame"].to_numpy()[on] * 0.1
    assert np.allclose(tr["y"].to_numpy()[on], 20.0 + 20.0 * t, atol=1e-3)
    x_true = change_x(1.5 * W, 0.5 * W, 8.0, duration=3.0)(t)
    assert np.allclose(tr["x"].to_numpy()[on], x_true, atol=1e-3)
    alone, rep1 = read_commonroad(folder, split_seed=None, stitch=False)
    assert rep1.stitched_windows == 0
    assert "left" not in set(alone.scenarios["kind"])  # 8 s windows cut the change apart


def test_orientations_of_another_projection_are_turned_to_the_motion(tmp_path):
    """Orientations 1.9 deg off the direction of motion (MONA's) would read as a sideways
    speed of 0.66 m/s at 20 m/s; the reader measures the offset and turns them back."""
    folder, _ = _windows(tmp_path, turn=np.radians(-1.9))
    sset, rep = read_commonroad(folder, split_seed=None)
    (off,) = rep.orientation_offsets_deg.values()
    assert off == pytest.approx(1.9, abs=0.05)
    keep = _scenario(sset, 2)
    tr = sset.tracks[(sset.tracks["scenario_id"] == keep["scenario_id"]) & sset.tracks["is_ego"]]
    assert np.abs(tr["vx"]).max() < 0.05 and np.allclose(tr["x"], 2.5 * W, atol=0.01)


def _long_recording(tmp_path):
    """Four consecutive 8 s windows at 5 Hz (8 s to 40 s of a recording, ids persist): vehicle
    1 changes 2 -> 1 at 12 s, vehicle 3 changes 1 -> 2 at 36 s, vehicle 4 (from 18 s) changes
    3 -> 2 at 25 s, and vehicle 2 keeps lane 3 beside them all: with 16 s blocks it is in every
    block."""
    road = Road(n_lanes=3, length=900.0)
    cars = [
        (1, change_x(1.5 * W, 0.5 * W, 12.0, duration=3.0), line(-130.0, 20.0), 0.0),
        (2, const(2.5 * W), line(-100.0, 20.0), 0.0),
        (3, change_x(0.5 * W, 1.5 * W, 36.0, duration=3.0), line(-70.0, 20.0), 0.0),
        (4, change_x(2.5 * W, 1.5 * W, 25.0, duration=3.0), line(50.0, 20.0), 18.0),
    ]
    folder = tmp_path / "rec"
    folder.mkdir()
    for first in (40, 80, 120, 160):
        name = f"DEU_Test-1_{first}_T-{first + 39}"
        vs = []
        for vid, x, y, t_in in cars:
            steps = np.arange(40)[(first + np.arange(40)) * 0.2 >= t_in - 1e-9]
            if len(steps):
                vs.append({"id": vid, "x": x, "y": y, "steps": steps})
        write_scenario(folder / f"{name}.xml", road, vs, name, dt=0.2, t0_step=first)
    return folder


def _vehicle_splits(sset):
    tr = sset.tracks.merge(sset.scenarios[["scenario_id", "recording", "split"]], on="scenario_id")
    return tr.groupby(["recording", "agent_id"])["split"].nunique()


def test_split_blocks_keep_traffic_and_vehicles_apart(tmp_path):
    """Each scenario is cut to the block of its reference frame, less half the gap at each
    edge that borders another block (not at the recording's ends), so scenarios of two blocks
    are ``gap_s`` apart; after the split no vehicle, in any role, is in two splits. Mutants:
    without the cut at the edges, or without :func:`~arnp_pyro.data.schema.keep_vehicles_apart`,
    this fails."""
    folder = _long_recording(tmp_path)
    block, gap, first, last = 160, 20, 80, 398  # frames: 16 s blocks, 2 s gap, 8 s .. 39.8 s
    unsplit, rep0 = read_commonroad(folder, split_seed=None, block_s=16.0, gap_s=2.0)
    assert set(unsplit.scenarios["ego_vehicle_id"]) == {1, 2, 3, 4}
    assert rep0.trimmed_to_block == 4 and rep0.dropped_at_blocks == 0
    ego = unsplit.tracks[unsplit.tracks["is_ego"]]
    for sid, fr in ego.groupby("scenario_id")["frame"]:
        b = int(unsplit.scenarios.set_index("scenario_id").loc[sid, "block"].rsplit("-b", 1)[1])
        lo = b * block + gap // 2 if b * block > first else first
        hi = (b + 1) * block - gap // 2 if (b + 1) * block <= last else last + 1
        assert lo <= fr.min() and fr.max() < hi, (sid, b, fr.min(), fr.max())
    assert sorted(unsplit.scenarios["block"].str[-2:]) == ["b0", "b1", "b1", "b2"]
    assert len(unsplit.tracks.groupby("agent_id")["scenario_id"].nunique()) == 4
    assert (_vehicle_splits(unsplit) == 1).all()  # one split ("") before the split

    sset, rep = read_commonroad(folder, split_seed=0, block_s=16.0, gap_s=2.0)
    assert rep.vehicles_in_two_splits >= 1 and rep.dropped_shared_vehicle >= 1
    assert (_vehicle_splits(sset) == 1).all()
    assert len(sset) == len(unsplit) - rep.dropped_shared_vehicle
    assert sset.meta["report"]["dropped_shared_vehicle"] == rep.dropped_shared_vehicle


def _rts(series, dt, noise):
    """A mutant of the causal filter: the Rauch-Tung-Striebel smoother (reads the future)."""
    from pykalman import KalmanFilter

    from arnp_pyro.data.smoothing import transition

    F, Q = transition(dt, noise.q)
    out = []
    for z in series:
        kf = KalmanFilter(F, np.eye(2, 3), Q, observation_covariance=np.diag([noise.r_p**2,
                          noise.r_v**2]), initial_state_mean=np.r_[z[0], 0.0],
                          initial_state_covariance=np.diag([noise.r_p**2, noise.r_v**2,
                          noise.a0**2]))  # fmt: skip
        out.append(kf.smooth(z)[0])
    return out, 0.0


@pytest.mark.parametrize("mutant", [False, True])
def test_smoothing_is_causal_on_read(tmp_path, monkeypatch, mutant):
    """Read with ``smooth``, two recordings that differ only after 9 s (the ego speeds up)
    give the same tracks, every vehicle and column, at every frame before 9 s, and other ones
    after; the smoothed states differ from the recorded ones. The RTS smoother fails."""
    pytest.importorskip("pykalman")
    if mutant:
        monkeypatch.setattr("arnp_pyro.data.smoothing.filter_tracks", _rts)
    road = Road(n_lanes=3, length=600.0)
    later = lambda t: 20.0 + 20.0 * t + np.clip(np.asarray(t) - 9.0, 0, None) ** 2  # noqa: E731
    sets = []
    for i, y in enumerate((line(20.0, 20.0), later)):
        cars = [
            {"id": 1, "x": change_x(1.5 * W, 0.5 * W, 5.0), "y": y, "steps": np.arange(70)},
            {"id": 2, "x": const(2.5 * W), "y": line(50.0, 19.0), "steps": np.arange(70)},
        ]
        f = write_scenario(tmp_path / f"r{i}.xml", road, cars, dt=0.2)
        sets.append(read_commonroad(f, split_seed=None, smooth=True)[0].tracks)
    raw = read_commonroad(tmp_path / "r0.xml", split_seed=None)[0].tracks
    a, b = (s.sort_values(["scenario_id", "agent_id", "frame"]).reset_index(drop=True)
            for s in sets)  # fmt: skip
    assert list(a["scenario_id"]) == list(b["scenario_id"])
    cols = ["x", "y", "vx", "vy", "ax", "ay"]
    before = a["frame"] < 90
    same = np.allclose(a.loc[before, cols], b.loc[before, cols], atol=1e-12, rtol=0)
    assert same != mutant
    assert not np.allclose(a.loc[~before, "y"], b.loc[~before, "y"])
    raw = raw.sort_values(["scenario_id", "agent_id", "frame"]).reset_index(drop=True)
    assert not np.allclose(a[cols], raw[cols])


def _converter_windows(tmp_path, name_rule="converter"):
    """Windows as ``commonroad-dataset-converter`` 2025.1 writes INTERACTION: a benchmark id
    ``_<recording><first frame>_T-<last frame>``, the recording's own frame numbers as time
    steps, and ``timeStepSize="0.04"`` for 10 Hz frames. Recording 3 has two consecutive
    windows (frames 1..80 and 81..160) in which vehicle 1 changes 2 -> 1 at 8 s, across their
    boundary; recording 4's window of the same frames holds another vehicle with id 1."""
    road = Road(n_lanes=3, length=600.0)
    ego = {"id": 1, "x": change_x(1.5 * W, 0.5 * W, 8.0, duration=3.0), "y": line(20.0, 20.0)}
    keep = {"id": 2, "x": const(2.5 * W), "y": line(40.0, 19.0)}
    other = {"id": 1, "x": const(0.5 * W), "y": line(10.0, 25.0)}
    folder = tmp_path / "conv"
    folder.mkdir()
    for rec, first, cars in ((3, 1, [ego, keep]), (3, 81, [ego, keep]), (4, 1, [other])):
        last = first + 79
        name = f"DEU_Test-1_{rec}{first}_T-{last}" if name_rule == "converter" else (
            f"DEU_Test-1_{first}_T-{last}")  # fmt: skip
        vs = [dict(c, steps=np.arange(first, last + 1)) for c in cars]
        write_scenario(folder / f"{name}.xml", road, vs, name, dt=0.1, declared_dt=0.04)
    return folder


def test_converter_windows_are_stitched_and_read_at_their_true_step(tmp_path):
    """The converter's windows of one recording are joined (the change across their boundary
    is kept), another recording's are not, and the declared 0.04 s step, which the motion
    contradicts, is replaced by 0.1 s: the velocity check then agrees with the positions."""
    sset, rep = read_commonroad(_converter_windows(tmp_path), split_seed=None)
    assert rep.files == 3 and rep.stitched_windows == 2 and rep.vehicles == 2 + 1
    assert set(map(tuple, rep.time_steps_corrected.values())) == {(0.04, 0.1)}
    assert rep.velocity_check["rms_vx"] < 0.1 and rep.velocity_check["rms_vy"] < 0.1
    ego = sset.scenarios[(sset.scenarios["kind"] == "left")]
    assert len(ego) == 1 and ego["ego_vehicle_id"].iloc[0] == 1
    tr = sset.tracks[(sset.tracks["scenario_id"] == ego["scenario_id"].iloc[0])
                     & sset.tracks["is_ego"]]  # fmt: skip
    assert np.allclose(tr["vy"], 20.0, atol=0.05)  # 20 m/s, not the 50 m/s the 0.04 s says


def test_the_step_correction_is_needed(tmp_path, monkeypatch):
    """Mutant: the declared step kept. The tracks then move 2.5 times their recorded speeds
    and the check says so."""
    import arnp_pyro.data.readers.commonroad as cr

    monkeypatch.setattr(cr, "time_step_from_motion", lambda samples, dt: None)
    _, rep = read_commonroad(_converter_windows(tmp_path), split_seed=None)
    assert rep.velocity_check["rms_vy"] > 10.0


def test_a_vehicle_recorded_between_two_frames_only_is_skipped(tmp_path):
    """A 25 Hz file whose vehicle is seen only at 0.04 s and 0.08 s, between two of the 0.1 s
    frames (a converter's window edge), reads without error; the others are read as before."""
    road = Road(n_lanes=2, length=400.0)
    cars = [
        {"id": 1, "steps": np.arange(0, 251), "x": const(0.5 * W), "y": line(20.0, 20.0)},
        {"id": 2, "steps": np.arange(1, 3), "x": const(1.5 * W), "y": line(60.0, 20.0)},
    ]
    path = write_scenario(tmp_path / "edge.xml", road, cars, dt=0.04)
    sset, rep = read_commonroad(path, split_seed=None)
    assert rep.vehicles == 2 and set(sset.scenarios["ego_vehicle_id"]) == {1}


def test_every_parallel_lane_is_a_main_lane_outside_the_ngsim_sites(tmp_path):
    """A map of another site with seven lanes: all seven are main lanes (NGSIM's numbering of
    main lanes, 1-6 at I-80, 1-5 at US-101, is for those sites alone); a change 7 -> 6 is kept
    as an ordinary change, not one onto an auxiliary lane."""
    road = Road(n_lanes=7, length=400.0)
    cars = [{"id": 1, "steps": np.arange(0, 101), "x": change_x(6.5 * W, 5.5 * W, 5.0),
             "y": line(40.0, 20.0)}]  # fmt: skip
    sset, rep = read_commonroad(write_scenario(tmp_path / "wide.xml", road, cars),
                                split_seed=None)  # fmt: skip
    assert rep.lanes["DEU_Test-1_1_T-1"]["main"] == [1, 2, 3, 4, 5, 6, 7]
    assert rep.lanes["DEU_Test-1_1_T-1"]["auxiliary"] == [] and rep.lane_changes_auxiliary == 0
