import numpy as np
import pandas as pd
import pytest
from scipy.io import savemat

from arnp_pyro.data import (
    SchemaError,
    detect_format,
    load_any,
    read_kinematics_csv,
    read_lc_mat,
    read_ngsim,
    render_worlds_ngsim,
    simulate,
    write_lc_mat,
    write_ngsim_raw,
)
from arnp_pyro.data.simulator import SimConfig, simulate_worlds


@pytest.fixture(scope="module")
def ngsim_truth(tmp_path_factory):
    cfg = SimConfig(n_scenarios=4, seed=21)
    worlds, _ = simulate_worlds(cfg)
    raw = render_worlds_ngsim(worlds, cfg)
    d = tmp_path_factory.mktemp("ngsim")
    write_ngsim_raw(raw, d / "trajectories-0400-0415.txt")
    return simulate(cfg), raw, d / "trajectories-0400-0415.txt"


def _compare(truth, got):
    """(presence agreement, ego RMS errors, fraction of neighbour frames within 0.3 m)."""
    assert len(got) == len(truth)
    errs = {c: [] for c in ("x", "y", "vx", "vy")}
    agree, close = [], []
    for sid_t, sid_g in zip(truth.scenarios["scenario_id"], got.scenarios["scenario_id"]):
        a = truth.frames[truth.frames["scenario_id"] == sid_t].sort_values(["role", "frame"])
        b = got.frames[got.frames["scenario_id"] == sid_g].sort_values(["role", "frame"])
        agree.append((a["present"].to_numpy() == b["present"].to_numpy()).mean())
        both = a["present"].to_numpy() & b["present"].to_numpy()
        ego = (a["role"] == "ego").to_numpy()
        for c in errs:
            errs[c].append(a[c].to_numpy()[ego] - b[c].to_numpy()[ego])
        d = np.hypot(a["x"].to_numpy() - b["x"].to_numpy(), a["y"].to_numpy() - b["y"].to_numpy())
        close.append(d[both & ~ego] < 0.3)
    rms = {c: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for c, v in errs.items()}
    # a neighbour exactly at the ahead/alongside boundary may swap role for a frame
    return float(np.mean(agree)), rms, float(np.concatenate(close).mean())


def test_ngsim_round_trip_recovers_scenarios(ngsim_truth):
    truth, _, path = ngsim_truth
    got, rep = read_ngsim(path, site="i80")
    assert rep.kept == 4 and rep.lane_changes_found == 4
    assert list(got.scenarios["direction"]) == list(truth.scenarios["direction"])
    agree, rms, close = _compare(truth, got)
    assert agree > 0.99 and close > 0.99
    # within smoothing error (the truth holds OU wander the smoother removes)
    assert rms["x"] < 0.05 and rms["y"] < 0.05
    assert rms["vx"] < 0.15 and rms["vy"] < 0.25, rms


def test_ngsim_csv_with_header_and_small_chunks(ngsim_truth, tmp_path):
    truth, raw, _ = ngsim_truth
    csv = raw.assign(
        Location="i-80", O_Zone=0, D_Zone=0, Int_ID=0, Section_ID=0, Direction=2, Movement=1
    )
    write_ngsim_raw(csv, tmp_path / "NGSIM.csv", header=True)
    got, rep = read_ngsim(tmp_path / "NGSIM.csv", site="i80", chunksize=7_000)
    assert rep.kept == 4 and rep.locations == ["i-80"]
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
    r["Lane_ID"] = r["Lane_ID"] + 5  # every lane beyond the main lanes 1-6, except lane 6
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
    write_lc_mat(small_sim, tmp_path / "lc.mat")
    got = read_lc_mat(tmp_path / "lc.mat")
    assert len(got) == len(small_sim)
    assert list(got.scenarios["direction"]) == list(small_sim.scenarios["direction"])
    for sid_t, sid_g in zip(small_sim.scenarios["scenario_id"][:3], got.scenarios["scenario_id"]):
        a = small_sim.frames[small_sim.frames["scenario_id"] == sid_t]
        b = got.frames[got.frames["scenario_id"] == sid_g]
        for role in ("ego", "target_front", "target_alongside"):
            ra = a[a["role"] == role].iloc[:200]
            rb = b[b["role"] == role]
            assert (ra["present"].to_numpy() == rb["present"].to_numpy()).all()
            p = ra["present"].to_numpy()
            assert np.allclose(ra["x"].to_numpy()[p], rb["x"].to_numpy()[p])
            assert np.allclose(ra["t"].to_numpy(), rb["t"].to_numpy())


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
    f = got.frames
    assert not f[f["role"] == "following"]["present"].any()
    assert f[f["role"] == "front"]["present"].all()
    assert got.scenarios["direction"][0] == "left"
    assert got.scenarios["maneuver_start_t"][0] == pytest.approx(-4.1)
    e = f[f["role"] == "ego"]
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
    e = got.frames[got.frames["role"] == "ego"]
    k0 = int(np.flatnonzero(np.abs(e["t"].to_numpy()) < 1e-9)[0])
    assert abs(k0 - 50) <= 1  # half of the shift at the symmetric bump's peak
    assert e["y"].iloc[-1] == pytest.approx(8.0 * 9.9)
    assert not got.has_neighbours and got.scenarios["direction"][0] == "left"
    df.loc[7, "target_vel_y"] = np.nan
    df.to_csv(tmp_path / "leftlc_bad.csv", index=False)
    with pytest.raises(SchemaError, match=r"column 'target_vel_y' row 9"):
        read_kinematics_csv(tmp_path / "leftlc_bad.csv")


def test_real_kinematics_files(real_folder):
    s = load_any(real_folder)
    assert len(s) == 165
    assert (s.scenarios["direction"] == "left").sum() == 124


def test_detect_format(tmp_path, small_sim):
    small_sim.save(tmp_path / "s")
    assert detect_format(tmp_path / "s") == "scenarios"
    (tmp_path / "junk.txt").write_text("hello world\n")
    with pytest.raises(SchemaError, match="unknown format"):
        detect_format(tmp_path / "junk.txt")
