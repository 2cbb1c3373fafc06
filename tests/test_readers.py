import numpy as np
import pandas as pd
import pytest
import torch
from ngsim_fixtures import render_worlds_ngsim, write_ngsim_raw
from scipy.io import savemat

from arnp_pyro.data import (
    SchemaError,
    TaskConfig,
    TaskSet,
    detect_format,
    load_any,
    read_kinematics_csv,
    read_lc_mat,
    read_ngsim,
    simulate,
    write_lc_mat,
)
from arnp_pyro.data.simulator import SimConfig, simulate_worlds
from arnp_pyro.data.tasks import FEATURE_NAMES


@pytest.fixture(scope="module")
def ngsim_truth(tmp_path_factory):
    cfg = SimConfig(n_scenarios=4, seed=21)
    worlds, _ = simulate_worlds(cfg)
    raw = render_worlds_ngsim(worlds, cfg)
    d = tmp_path_factory.mktemp("ngsim")
    write_ngsim_raw(raw, d / "trajectories-0400-0415.txt")
    return simulate(cfg), raw, d / "trajectories-0400-0415.txt"


def _compare(truth, got):
    """Round trip through the raw NGSIM format, judged on what the models see: the causal
    inputs at every t0 (roles computed from each side's tracks) and the ego's states.

    Returns (presence agreement, ego RMS errors, fraction of present neighbour positions
    within 0.3 m)."""
    truth = truth.where(kind=("left", "right"))
    got = got.where(kind=("left", "right"))
    assert len(got) == len(truth)
    assert list(got.scenarios["kind"]) == list(truth.scenarios["kind"])
    cfg = TaskConfig(protocol="causal", ego_features="yes")
    ta, tb = TaskSet(truth, cfg), TaskSet(got, cfg)
    pairs = [p for p in ta.eval_pairs if ta.tensors.t[p] >= -7.0]  # the reader drops 2 s
    # the same scenario (in order) at the same t0
    pb = [(m, int(np.flatnonzero(np.abs(tb.tensors.t[m] - ta.tensors.t[m, k]) < 1e-6)[0]))
          for m, k in pairs]  # fmt: skip
    a, b = ta.batch(pairs), tb.batch(pb)
    pres = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith("_present")]
    pa, pbp = a.xc[..., pres] > 0, b.xc[..., pres] > 0
    agree = float((pa == pbp).float().mean())
    both = pa[..., :-1] & pbp[..., :-1]  # neighbour slots
    dx = (a.xc[..., 0:40:5] - b.xc[..., 0:40:5])[both]
    dy = (a.xc[..., 1:40:5] - b.xc[..., 1:40:5])[both]
    close = float((torch.hypot(dx, dy) < 0.3).float().mean())
    ego = [FEATURE_NAMES.index(f"ego_{c}") for c in ("dx", "dy", "vx", "vy")]
    m = a.xc[..., FEATURE_NAMES.index("ego_present")] > 0
    err = (a.xc[..., ego] - b.xc[..., ego])[m]
    rms = dict(zip(("x", "y", "vx", "vy"), err.pow(2).mean(0).sqrt().tolist(), strict=True))
    return agree, rms, close


def test_ngsim_round_trip_recovers_scenarios(ngsim_truth):
    truth, _, path = ngsim_truth
    got, rep = read_ngsim(path, site="i80")
    assert rep.kept == 4 and rep.lane_changes_found == 4
    assert rep.keep_windows_found > rep.keep_windows == 4  # at most one keep per change
    assert rep.keep_windows == (got.scenarios["kind"] == "keep").sum()
    everything, rep2 = read_ngsim(path, site="i80", keeps_per_change=None)
    assert rep2.keep_windows == rep.keep_windows_found
    kept_keeps = rep2.keep_windows - rep2.dropped_at_blocks + rep2.lane_changes_dropped_at_blocks
    assert kept_keeps == everything.kind_counts()["keep"]  # the rest cross a block's edge
    agree, rms, close = _compare(truth, got)
    assert agree > 0.99 and close > 0.99, (agree, close)
    # within the causal smoother's error (a polynomial over the past 2.1 s, read at its end)
    assert rms["x"] < 0.05 and rms["y"] < 0.05, rms
    assert rms["vx"] < 0.1 and rms["vy"] < 0.25, rms


def test_raw_ngsim_is_split_by_recording_time(ngsim_truth):
    """Each scenario's window lies in the block of the recording's clock of its reference
    frame, less half the gap at edges between blocks; split by block, no vehicle (in any
    role) is in two splits. Mutants: keeping every window, or splitting by scenario, fail."""
    path = ngsim_truth[2]
    block, gap = 600, 40  # frames: 60 s blocks, 4 s gap
    got, rep = read_ngsim(path, site="i80", keeps_per_change=None, block_s=60.0, gap_s=4.0)
    assert rep.dropped_at_blocks > 0
    sc = got.scenarios.set_index("scenario_id")
    span = got.tracks.groupby("scenario_id")["frame"].agg(["min", "max"])
    first = got.tracks["frame"].min()
    for sid, (lo, hi) in span.iterrows():
        b = int(sc.loc[sid, "block"].rsplit("-b", 1)[1])
        assert int(sc.loc[sid, "reference_frame_id"]) // block == b
        assert lo >= (b * block + gap // 2 if b * block > first else first)
        assert hi <= (b + 1) * block - 1 - gap // 2 or (b + 1) * block > span["max"].max()
    split = got.with_split(seed=0)
    assert split.scenarios["block"].groupby(split.scenarios["split"]).nunique().min() >= 1
    tr = split.tracks.merge(split.scenarios[["scenario_id", "recording", "split"]])
    assert (tr.groupby(["recording", "agent_id"])["split"].nunique() == 1).all()
    assert "vehicles_apart" in split.meta
    by_scenario = got.with_split(seed=0, group="scenario_id")  # the mutant: no blocks
    tr = by_scenario.tracks.merge(by_scenario.scenarios[["scenario_id", "recording", "split"]])
    assert (tr.groupby(["recording", "agent_id"])["split"].nunique() > 1).any()


def test_ngsim_csv_with_header_and_small_chunks(ngsim_truth, tmp_path):
    truth, raw, _ = ngsim_truth
    csv = raw.assign(
        Location="i-80", O_Zone=0, D_Zone=0, Int_ID=0, Section_ID=0, Direction=2, Movement=1
    )
    write_ngsim_raw(csv, tmp_path / "NGSIM.csv", header=True)
    got, rep = read_ngsim(tmp_path / "NGSIM.csv", site="i80", chunksize=7_000)
    assert rep.kept == 4 and rep.locations == ["i-80"]
    assert got.scenarios["recording"].str.endswith(":i-80").all()
    agree, rms, close = _compare(truth, got)
    assert agree > 0.99 and close > 0.99 and rms["x"] < 0.05


def test_ngsim_edge_events_skipped_and_counted(ngsim_truth, tmp_path):
    _, raw, _ = ngsim_truth
    ego_ids = raw.groupby("Vehicle_ID")["Lane_ID"].nunique()
    ego_ids = ego_ids[ego_ids > 1].index
    first = ego_ids[0]
    rows = raw[raw["Vehicle_ID"] == first]
    change = rows["Frame_ID"].to_numpy()[np.flatnonzero(np.diff(rows["Lane_ID"].to_numpy()))[0] + 1]
    cut = raw[~((raw["Vehicle_ID"] == first) & (raw["Frame_ID"] > change + 50))]
    write_ngsim_raw(cut, tmp_path / "t.txt")
    got, rep = read_ngsim(tmp_path / "t.txt", site="i80")
    assert rep.skipped_edge == 1 and rep.kept == 3


def test_ramp_lane_changes_left_out(ngsim_truth, tmp_path):
    _, raw, _ = ngsim_truth
    r = raw.copy()
    r["Lane_ID"] = r["Lane_ID"] + 6  # every lane beyond the main lanes 1-6
    write_ngsim_raw(r, tmp_path / "t.txt")
    with pytest.raises(SchemaError, match="no usable lane change"):
        read_ngsim(tmp_path / "t.txt", site="i80")


def test_truncated_ngsim_file_names_row_and_column(ngsim_truth, tmp_path):
    _, _, path = ngsim_truth
    text = path.read_text().splitlines()
    last = text[1000].split()
    text[1000] = " ".join(last[:9])  # a line cut after v_Length
    (tmp_path / "t.txt").write_text("\n".join(text[:1001]) + "\n")
    with pytest.raises(SchemaError, match=r"row 1001.*column 'v_Width'"):
        read_ngsim(tmp_path / "t.txt")


def test_metres_read_as_feet_refused(ngsim_truth, tmp_path):
    _, raw, _ = ngsim_truth
    m = raw.copy()
    for c in ("Local_X", "Local_Y", "v_Length", "v_Width"):
        m[c] = m[c] * 0.3048  # a file already in metres
    write_ngsim_raw(m, tmp_path / "t.txt")
    with pytest.raises(SchemaError, match="looks like metres"):
        read_ngsim(tmp_path / "t.txt")


def test_conflicting_duplicate_rows_refused_identical_dropped(ngsim_truth, tmp_path):
    _, raw, _ = ngsim_truth
    dup = pd.concat([raw, raw.iloc[[50]]], ignore_index=True)
    write_ngsim_raw(dup, tmp_path / "a.txt")
    _, rep = read_ngsim(tmp_path / "a.txt", site="i80")
    assert rep.duplicate_rows_dropped == 1
    bad = raw.iloc[[50]].copy()
    bad["Local_X"] += 3.0
    write_ngsim_raw(pd.concat([raw, bad], ignore_index=True), tmp_path / "b.txt")
    with pytest.raises(SchemaError, match="duplicate"):
        read_ngsim(tmp_path / "b.txt", site="i80")


def test_lc_mat_round_trip(small_sim, tmp_path):
    changes = small_sim.where(kind=("left", "right"))
    write_lc_mat(changes, tmp_path / "lc.mat")
    got = read_lc_mat(tmp_path / "lc.mat")
    assert len(got) == len(changes) and got.fixed_roles
    assert list(got.scenarios["kind"]) == list(changes.scenarios["kind"])
    # the file's five vehicles are those the paper protocol chooses at the crossing: the
    # positions it gives at t0 = 0 are the same from the simulator's tracks and from the file
    cfg = TaskConfig(protocol="paper")
    ta, tb = TaskSet(changes, cfg), TaskSet(got, cfg)
    pa = [(m, int(np.flatnonzero(np.abs(ta.tensors.t[m]) < 1e-6)[0])) for m in range(len(ta))]
    pb = [(m, int(np.flatnonzero(np.abs(tb.tensors.t[m]) < 1e-6)[0])) for m in range(len(tb))]
    a, b = ta.batch(pa), tb.batch(pb)
    keep = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith(("_dx", "_dy", "_present"))]
    k = a.xc.shape[1] - 1  # the context frames up to t0 (the file starts 10 s before)
    assert torch.allclose(a.xc[:, k, :, keep], b.xc[:, k, :, keep], atol=1e-4)
    assert torch.allclose(a.yt, b.yt, atol=1e-4)
    with pytest.raises(SchemaError, match="LC_NGSIM roles"):
        TaskSet(got, TaskConfig(protocol="causal"))


def _veh(n, x0=1.8, absent=False):
    x = np.full(n, 10000.0) if absent else x0 - np.linspace(0, 3.6, n)
    return {
        "x": x,
        "y": np.linspace(0, 150, n),
        "len": 4.5,
        "wid": 1.8,
        "v": np.full(n, 7.5),
        "a": np.zeros(n),
    }


def test_lc_mat_hand_made_absent_neighbour(tmp_path):
    n = 200
    sc = {
        "veh_s": _veh(n),
        "veh_f": _veh(n, 1.8),
        "veh_r": _veh(n, absent=True),
        "veh_ft": _veh(n, -1.8),
        "veh_rt": _veh(n, -1.8),
        "veh_st": _veh(n, absent=True),
        "points": np.array([60.0, 140.0]),
    }
    arr = np.empty((1, 1), dtype=object)
    arr[0, 0] = sc
    savemat(tmp_path / "one.mat", {"lc_data": arr})
    got = read_lc_mat(tmp_path / "one.mat")
    f = got.tracks
    roles = f.groupby("fixed_role")["frame"].count().to_dict()
    assert roles == {"": n, "front": n, "target_front": n, "target_following": n}
    assert got.scenarios["kind"][0] == "left"
    assert got.scenarios["maneuver_start_t"][0] == pytest.approx(-4.1)
    e = got.ego
    assert e["vy"].to_numpy()[50] == pytest.approx(150 / 199 / 0.1, rel=1e-6)


def test_lc_mat_bad_input(tmp_path):
    savemat(tmp_path / "x.mat", {"something": np.zeros(3)})
    with pytest.raises(SchemaError, match="no variable 'lc_data'"):
        read_lc_mat(tmp_path / "x.mat")
    arr = np.empty((1, 1), dtype=object)
    arr[0, 0] = {"veh_s": _veh(200)}
    savemat(tmp_path / "y.mat", {"lc_data": arr})
    with pytest.raises(SchemaError, match=r"lc_data\{1\}: missing field"):
        read_lc_mat(tmp_path / "y.mat")


def test_kinematics_reader(tmp_path):
    n = 100
    t = np.arange(n) * 0.1
    vx = -0.9 * np.exp(-((t - 5) ** 2) / 2)
    df = pd.DataFrame(
        {
            "veh_id": 1,
            "target_vel_x": vx,
            "target_vel_y": 8.0,
            "target_acc_x": 0.0,
            "target_acc_y": 0.0,
        }
    )
    df.to_csv(tmp_path / "leftlc_test.csv", index=False)
    got = read_kinematics_csv(tmp_path / "leftlc_test.csv")
    e = got.ego
    k0 = int(np.flatnonzero(np.abs(e["t"].to_numpy()) < 1e-9)[0])
    assert abs(k0 - 50) <= 1  # half of the shift at the symmetric bump's peak
    assert e["y"].iloc[-1] == pytest.approx(8.0 * 9.9)
    assert not got.has_neighbours and got.scenarios["kind"][0] == "left"
    df.loc[7, "target_vel_y"] = np.nan
    df.to_csv(tmp_path / "leftlc_bad.csv", index=False)
    with pytest.raises(SchemaError, match=r"column 'target_vel_y' row 9"):
        read_kinematics_csv(tmp_path / "leftlc_bad.csv")


def test_through_kinematics_reader_reads_a_simulated_set_like_the_real_files(tmp_path):
    """A simulated set seen through the kinematics reader: each sequence cut to the length of
    one of ``like``'s sequences of its class, its velocities kept, its positions integrated
    from them, and t = 0 moved from the simulator's marking crossing to the first frame with
    half of the lateral shift covered (the middle, for a keep)."""
    from arnp_pyro.data import read_kinematics_folder
    from arnp_pyro.data.readers.kinematics import through_kinematics_reader

    def write(name, lengths):
        parts = []
        for i, n in enumerate(lengths):
            t = np.arange(n) * 0.1
            vx = -0.8 * np.exp(-((t - 0.6 * t[-1]) ** 2) / 2) * name.startswith("left")
            parts.append(pd.DataFrame({"veh_id": i, "target_vel_x": vx, "target_vel_y": 8.0,
                                       "target_acc_x": 0.0, "target_acc_y": 0.0}))  # fmt: skip
        pd.concat(parts).to_csv(tmp_path / name, index=False)

    write("leftlc_like.csv", [60, 80])
    write("lk_like.csv", [50])
    like = read_kinematics_folder(tmp_path)
    sim = simulate(n_scenarios=8, seed=2, vehicles_per_lane=2).ego_only()
    kinds = sim.scenarios.set_index("scenario_id")["kind"]
    assert {"keep"} < set(kinds)
    for ref, sizes in ((None, None), (like, {"keep": {50}, "change": {60, 80}})):
        got = through_kinematics_reader(sim, like=ref, seed=0)
        assert list(got.scenarios["scenario_id"]) == list(sim.scenarios["scenario_id"])
        assert list(got.scenarios["kind"]) == list(sim.scenarios["kind"])
        for sid, g in got.ego.groupby("scenario_id"):
            src = sim.ego[sim.ego["scenario_id"] == sid]
            n = len(g)
            cls = "keep" if kinds[sid] == "keep" else "change"
            assert n == len(src) if sizes is None else n in sizes[cls], (sid, n)
            # the velocities are the simulator's over the cut, in order
            vs = src["vx"].to_numpy()
            i = int(np.flatnonzero(np.isclose(vs, g["vx"].iat[0], atol=0, rtol=0))[0])
            np.testing.assert_array_equal(g["vx"].to_numpy(), vs[i : i + n])
            t, x = g["t"].to_numpy(), g["x"].to_numpy()
            k0 = int(np.flatnonzero(np.abs(t) < 1e-9)[0])
            if cls == "keep":
                assert k0 == n // 2
                continue
            frac = (x - x[0]) / (x[-1] - x[0])
            assert frac[k0] >= 0.5 > frac[k0 - 1]
            dx = np.diff(x) - 0.05 * (g["vx"].to_numpy()[1:] + g["vx"].to_numpy()[:-1])
            assert np.abs(dx).max() < 1e-9  # positions integrated from the velocities


def test_real_kinematics_files(real_folder):
    s = load_any(real_folder)
    assert s.kind_counts() == {"left": 124, "right": 41, "keep": 40}


def test_detect_format(tmp_path, small_sim):
    small_sim.save(tmp_path / "s")
    assert detect_format(tmp_path / "s") == "scenarios"
    (tmp_path / "junk.txt").write_text("hello world\n")
    with pytest.raises(SchemaError, match="unknown format"):
        detect_format(tmp_path / "junk.txt")


@pytest.fixture(scope="module")
def messy_ngsim(ngsim_truth):
    """The round-trip file made messy: shuffled rows, holes in eleven tracks, a 3 s fragment of
    a vehicle, 50 repeated rows, two locations (the combined CSV)."""
    _, raw, _ = ngsim_truth
    rng = np.random.default_rng(0)
    vids = raw["Vehicle_ID"].unique()
    drop = np.zeros(len(raw), bool)
    for v in rng.choice(vids, 10, replace=False):
        idx = np.flatnonzero(raw["Vehicle_ID"].to_numpy() == v)
        s = rng.integers(0, len(idx) - 30)
        drop[idx[s : s + rng.integers(3, 30)]] = True
    changers = raw.groupby("Vehicle_ID")["Lane_ID"].nunique()
    ego = raw[raw["Vehicle_ID"] == changers.index[changers > 1][0]]
    k = np.flatnonzero(np.diff(ego["Lane_ID"].to_numpy()))[0]
    drop[ego.index[k + 30 : k + 33]] = True  # a hole 3 s after a change: skipped (edge)
    frag = raw[raw["Vehicle_ID"] == vids[3]].iloc[:30].assign(Vehicle_ID=99_999)
    messy = pd.concat([raw[~drop], frag, raw.iloc[rng.choice(len(raw), 50)]], ignore_index=True)
    messy = messy.sample(frac=1.0, random_state=1).reset_index(drop=True)
    return messy.assign(
        Location=np.where(messy["Vehicle_ID"] % 2 == 0, "a", "b"),
        O_Zone=0,
        D_Zone=0,
        Int_ID=0,
        Section_ID=0,
        Direction=2,
        Movement=1,
    )


@pytest.mark.parametrize("header", [False, True])
def test_ngsim_buckets_give_the_whole_file_answer(messy_ngsim, tmp_path, monkeypatch, header):
    """Read in buckets of 20 s (each with its margin), the file gives the same tracks,
    scenarios and report as in one piece, while no window holds more than a fraction of it."""
    from arnp_pyro.data.readers import ngsim_rows as ngsim

    path = tmp_path / ("NGSIM.csv" if header else "t.txt")
    write_ngsim_raw(messy_ngsim if header else messy_ngsim.drop(columns="Location"), path,
                    header=header)  # fmt: skip
    held = []
    window = ngsim.Location.window

    def spy(self, b, bucket_frames, margin):
        rec = window(self, b, bucket_frames, margin)
        held.append(len(rec["vid"]))
        return rec

    monkeypatch.setattr(ngsim.Location, "window", spy)
    whole, rep_w = read_ngsim(path, site="i80", bucket_s=1e9, chunksize=20_000)
    assert max(held) > 0.4 * len(messy_ngsim)  # one location holds half the rows
    held.clear()
    parts, rep_p = read_ngsim(path, site="i80", bucket_s=20.0, chunksize=20_000)
    assert max(held) < 0.25 * len(messy_ngsim), max(held)
    assert rep_p.as_dict() == rep_w.as_dict()
    assert rep_p.duplicate_rows_dropped == 50 and rep_p.skipped_short_vehicle >= 1
    assert rep_p.skipped_edge >= 1 and rep_p.kept >= 3
    pd.testing.assert_frame_equal(parts.tracks, whole.tracks)
    pd.testing.assert_frame_equal(parts.scenarios, whole.scenarios)


def test_extract_ngsim_streams_the_same_set(ngsim_truth, tmp_path):
    from arnp_pyro.data import ScenarioSet
    from arnp_pyro.data.readers.ngsim import extract_ngsim

    _, _, path = ngsim_truth
    mem, rep = read_ngsim(path, site="i80", keeps_per_change=None)
    counts, rep2 = extract_ngsim(path, tmp_path / "out", site="i80", keeps_per_change=None,
                                 bucket_s=20.0)  # fmt: skip
    got = ScenarioSet.load(tmp_path / "out")
    assert counts == mem.kind_counts() and rep2.as_dict() == rep.as_dict()
    pd.testing.assert_frame_equal(got.tracks, mem.tracks)
    pd.testing.assert_frame_equal(got.scenarios, mem.scenarios)
    assert got.meta["report"] == rep.as_dict()
    with pytest.raises(SchemaError, match="no usable lane change"):
        extract_ngsim(path, tmp_path / "none", site="i80", main_lanes=(7, 8))
    assert not (tmp_path / "none").exists()  # nothing half-written
    with pytest.raises(ValueError, match="bucket_s must be > 0"):
        read_ngsim(path, bucket_s=0)
    with pytest.raises(TypeError, match="bucket_size"):
        read_ngsim(path, bucket_size=60)
