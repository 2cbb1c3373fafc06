"""The CommonRoad reader: projection onto road coordinates, lanes, scenarios, bad files.

Files are written by the tests with ``commonroad-io`` (:mod:`commonroad_fixtures`) from
vehicles given in road coordinates, so every projected number is checked against a known one.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")

import torch
from commonroad_fixtures import (
    Road,
    change_x,
    const,
    line,
    standard_vehicles,
    write_scenario,
)

from arnp_pyro.data import SchemaError, TaskConfig, TaskSet, detect_format, load_any
from arnp_pyro.data.readers.commonroad import read_commonroad
from arnp_pyro.data.readers.commonroad_roads import RoadFrame
from arnp_pyro.data.tasks import FEATURE_NAMES

W = 3.5
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "ngsim_us101_commonroad"


@pytest.fixture(params=["straight", "curved"])
def road(request):
    return Road() if request.param == "straight" else Road(radius=250.0, angle=-0.3)


def _read(path, **kw):
    return read_commonroad(path, split_seed=None, **kw)


def test_road_frame_projects_known_points(road):
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 12, 500)
    y = rng.uniform(5, 395, 500)
    frame = RoadFrame(road.to_map(np.zeros(801), np.linspace(0, road.length, 801)))
    px, py, _ = frame.project(road.to_map(x, y))
    tol = 0.002 if road.radius is None else 0.03  # the smoothed arc is a little inside
    np.testing.assert_allclose(px, x, atol=tol)
    np.testing.assert_allclose(py, y, atol=tol * (1 + 12 / (road.radius or 1e9) * 400))
    # the ends are extended straight: a point before the start has a negative arc length
    bx, by, _ = frame.project(
        road.to_map(np.array([1.0]), np.array([0.0]))
        - 5 * np.array([np.cos(road.angle), np.sin(road.angle)])
    )
    assert by[0] == pytest.approx(-5.0, abs=0.05) and bx[0] == pytest.approx(1.0, abs=0.05)


def test_tracks_in_road_coordinates(tmp_path, road):
    p = write_scenario(tmp_path / "road.xml", road, standard_vehicles(W))
    sset, rep = _read(p)
    sc = sset.scenarios.set_index("scenario_id")
    assert sorted(sc["kind"]) == ["keep", "keep", "left"]
    assert rep.lane_changes_kept == 1 and rep.keeps == 2
    ego_sid = sc.index[sc["kind"] == "left"][0]
    tr = sset.tracks[sset.tracks["scenario_id"] == ego_sid]
    ego = tr[tr["is_ego"]]
    t = ego["frame"].to_numpy() * 0.1
    x_true = change_x(1.5 * W, 0.5 * W, 5.0)(t)
    tol = 0.003 if road.radius is None else 0.03
    np.testing.assert_allclose(ego["x"], x_true, atol=tol)  # the front centre
    np.testing.assert_allclose(ego["y"], 60.0 + 20.0 * t, atol=max(0.01, tol))
    vx_true = change_x(1.5 * W, 0.5 * W, 5.0)(t + 1e-4) - change_x(1.5 * W, 0.5 * W, 5.0)(t - 1e-4)
    np.testing.assert_allclose(ego["vx"], vx_true / 2e-4, atol=0.02)
    np.testing.assert_allclose(ego["vy"], 20.0, atol=0.02)
    # the crossing: t = 0 at the first frame with the front centre on lane 1
    first_on_1 = int(np.flatnonzero(x_true < W)[0])
    assert ego["t"].iloc[first_on_1] == pytest.approx(0.0)
    assert list(ego["lane_id"].iloc[first_on_1 - 1 : first_on_1 + 1]) == [2, 1]
    assert sc.loc[ego_sid, "origin_lane"] == 2 and sc.loc[ego_sid, "target_lane"] == 1
    assert sc.loc[ego_sid, "n_lanes"] == 3
    assert sc.loc[ego_sid, "lane_width"] == pytest.approx(W, abs=0.01)
    # the vehicle that appears at step 30 has no row before it: absent, never NaN
    late = tr[tr["agent_id"] == 3]
    assert late["frame"].min() == 30 and len(late) == 91
    assert late["length"].iloc[0] == pytest.approx(12.0)
    np.testing.assert_allclose(late["x"], 2.5 * W - 0.3, atol=tol)
    assert set(late["lane_id"]) == {3}
    assert np.isfinite(tr[["x", "y", "vx", "vy", "ax", "ay"]].to_numpy()).all()
    assert rep.velocity_check["rms_vx"] < 0.02 and rep.velocity_check["rms_vy"] < 0.03


def test_every_vehicle_is_an_ego_and_tasks_build(tmp_path):
    p = write_scenario(tmp_path / "road.xml", Road(), standard_vehicles(W))
    sset, _ = _read(p)
    assert set(sset.scenarios["ego_vehicle_id"]) == {1, 2, 3}
    keep2 = sset.tracks[sset.tracks["scenario_id"].str.endswith("-2-60-keep")]
    assert keep2[keep2["is_ego"]]["agent_id"].unique().tolist() == [2]
    # lane 1's ego sees the changing vehicle (lanes 2 -> 1), not the one two lanes away
    assert set(keep2["agent_id"]) == {1, 2}
    ts = TaskSet(sset, TaskConfig(history_s=2.0, horizon_s=4.0))
    b = ts.batch(ts.eval_pairs[:4])
    assert b.xc.shape[1] == 21 and b.xt.shape[1] == 40
    b.check_finite()


def test_unstable_and_short_tracks_are_counted(tmp_path):
    # a vehicle wavering on a marking and coming back is neither a change nor a keep;
    # a vehicle seen for 3 s is too short
    def waver(t):
        return np.where((t > 4.0) & (t < 4.5), 1.0 * W - 0.1, 1.0 * W + 0.3)

    vehicles = [
        {"id": 7, "steps": np.arange(0, 101), "x": waver, "y": line(50.0, 20.0)},
        {"id": 8, "steps": np.arange(0, 31), "x": const(2.5 * W), "y": line(40.0, 20.0)},
    ]
    p = write_scenario(tmp_path / "waver.xml", Road(), vehicles)
    with pytest.raises(SchemaError, match="no vehicle with a usable piece"):
        _read(p)
    vehicles.append({"id": 9, "steps": np.arange(0, 101), "x": const(1.5 * W), "y": line(0, 20)})
    write_scenario(tmp_path / "waver.xml", Road(), vehicles)
    sset, rep = _read(p)
    assert list(sset.scenarios["ego_vehicle_id"]) == [9]
    assert rep.pieces_too_short == 1 and rep.lane_changes_kept == 0


def test_detected_by_load_any_and_imported_by_the_cli(tmp_path):
    from arnp_pyro.cli import main
    from arnp_pyro.data import ScenarioSet

    folder = tmp_path / "cr"
    folder.mkdir()
    write_scenario(folder / "a.xml", Road(), standard_vehicles(W), benchmark_id="DEU_Test-1_1_T-1")
    write_scenario(folder / "b.xml", Road(radius=300.0), standard_vehicles(W), "DEU_Test-2_1_T-1")
    assert detect_format(folder) == "commonroad"
    assert detect_format(folder / "a.xml") == "commonroad"
    direct = load_any(folder)
    assert len(direct) == 6 and set(direct.scenarios["map"]) == {"DEU_Test-1", "DEU_Test-2"}
    # the split keeps each map in one split
    assert direct.scenarios.groupby("map")["split"].nunique().max() == 1
    assert main(["commonroad", "import", "--input", str(folder), "--out", str(tmp_path / "o")]) == 0
    back = ScenarioSet.load(tmp_path / "o")
    assert back.tracks.equals(direct.tracks)
    assert list(back.scenarios["scenario_id"]) == list(direct.scenarios["scenario_id"])


def _ego_future(side: str, brake: float, t0: float = 5.0, width: float = W):
    """The ego of :func:`standard_vehicles` on lane 2 up to ``t0``, then ``side`` (a move of
    one lane starting 0.3 s after t0, or none) and a constant ``brake`` (m/s^2) from t0."""
    target = {"left": 0.5 * width, "keep": 1.5 * width, "right": 2.5 * width}[side]
    move = change_x(1.5 * width, target, t0 + 0.3 + 2.0)

    def x(t):
        return np.where(np.asarray(t) <= t0, 1.5 * width, move(t))

    def y(t):
        tau = np.clip(np.asarray(t, float) - t0, 0.0, None)
        return 60.0 + 20.0 * np.asarray(t, float) - 0.5 * brake * tau**2

    return x, y


def _forecast_at(tmp_path, side, brake, protocol, frame=50):
    vehicles = standard_vehicles(W)
    vehicles[0]["x"], vehicles[0]["y"] = _ego_future(side, brake)
    p = write_scenario(tmp_path / f"cf-{side}-{brake:+.0f}.xml", Road(radius=400.0), vehicles)
    sset, _ = _read(p)
    mine = sset.scenarios[sset.scenarios["ego_vehicle_id"] == 1]
    assert list(mine["kind"]) == [side]
    ts = TaskSet(sset, TaskConfig(protocol=protocol, history_s=2.0, horizon_s=4.0))
    return ts.batch([ts.pair_at(mine["scenario_id"].iloc[0], frame)])


@pytest.mark.parametrize("protocol", ["causal", "paper"])
def test_forecast_inputs_ignore_the_ego_future(tmp_path, protocol):
    """Counterfactual: only the ego's states after t0 (step 50) differ between the files; the
    inputs of the forecast at t0 must not move, and its targets must."""
    cases = (
        [("left", 0.0), ("keep", 0.0), ("right", 0.0), ("left", 2.0), ("keep", -1.0)]
        if protocol == "causal"
        else [("left", 0.0), ("left", 2.0), ("left", -1.0)]
    )
    batches = [_forecast_at(tmp_path, s, a, protocol) for s, a in cases]
    ref = batches[0]
    for c, b in zip(cases[1:], batches[1:], strict=True):
        for f in ("xc", "yc", "xt"):
            assert torch.equal(getattr(ref, f), getattr(b, f)), (c, f)
        assert not torch.equal(ref.yt, b.yt), c  # the futures really differ
    present = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith("_present")][:-1]
    assert ref.xc[..., present].sum() > 0  # neighbours are seen: the test has teeth


def _edit(src: Path, dst: Path, pattern: str, repl: str, count: int = 1) -> Path:
    text = src.read_text()
    new, n = re.subn(pattern, repl, text, count=count)
    assert n, f"pattern {pattern!r} not in the file"
    dst.write_text(new)
    return dst


def test_bad_files_are_refused_with_file_and_element(tmp_path):
    good = write_scenario(tmp_path / "good.xml", Road(), standard_vehicles(W))
    text = good.read_text()
    cut = tmp_path / "cut.xml"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(SchemaError, match="cut.xml: not a readable CommonRoad file"):
        _read(cut)
    # a non-finite position inside obstacle 3's trajectory
    i = text.index('<dynamicObstacle id="3"')
    j = text.index("<x>", text.index("<trajectory>", i))
    nan = tmp_path / "nan.xml"
    nan.write_text(text[:j] + "<x>nan</x>" + text[text.index("</x>", j) + 4 :])
    with pytest.raises(
        SchemaError, match=r"nan.xml: dynamicObstacle id=3 time step \d+: a non-fin"
    ):
        _read(nan)
    dt = _edit(good, tmp_path / "dt.xml", r'timeStepSize="0.1"', 'timeStepSize="2.5"')
    with pytest.raises(SchemaError, match=r'dt.xml: <commonRoad timeStepSize="2.5">: expected'):
        _read(dt)
    gap = tmp_path / "gap.xml"
    k = text.index("<time>", text.index("<trajectory>", i))
    k = text.index("<exact>", k) + len("<exact>")
    gap.write_text(text[:k] + "99" + text[text.index("</exact>", k) :])
    with pytest.raises(SchemaError, match="gap.xml: dynamicObstacle id=3: time steps are not"):
        _read(gap)
    nolanes = tmp_path / "nolanes.xml"
    nolanes.write_text(re.sub(r"<lanelet id=.*?</lanelet>", "", text, flags=re.S))
    with pytest.raises(SchemaError, match=r"nolanes.xml: the lanelet network is empty"):
        _read(nolanes)
    notcr = tmp_path / "other.xml"
    notcr.write_text("<?xml version='1.0'?><osm></osm>")
    with pytest.raises(SchemaError, match="other.xml: not a CommonRoad XML file"):
        read_commonroad(notcr)
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(SchemaError, match="empty_dir: no CommonRoad XML file"):
        read_commonroad(empty)


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data/ngsim_us101_commonroad absent")
def test_real_us101_commonroad_files():
    sset, rep = read_commonroad(SHARED)
    # the data's README: 22 files, 709 tracks, 37 changes that hold the new lane >= 1 s
    assert rep.files == 22 and rep.vehicles == 709
    assert 25 <= rep.lane_changes_found - rep.skipped_unstable <= 45
    assert rep.lane_changes_kept >= 20 and rep.keeps >= 300
    lanes = next(iter(rep.lanes.values()))
    assert lanes["main"] == [1, 2, 3, 4, 5]
    tr = sset.tracks
    assert tr["x"].between(-1.0, 25.0).all()  # five lanes and the auxiliary lane
    assert set(tr["lane_id"]) <= {1, 2, 3, 4, 5, 6, 7}
    # recorded velocities agree with the positions' finite differences
    assert rep.velocity_check["rms_vx"] < 0.5 and rep.velocity_check["rms_vy"] < 0.5
    assert abs(rep.velocity_check["mean_vy"]) < 0.1
    # lanes from lanelets against lanes from the lateral position
    ego = tr[tr["is_ego"]]
    guess = (
        np.floor(ego["x"] / ego.merge(sset.scenarios, on="scenario_id")["lane_width"].values) + 1
    )
    assert (guess.to_numpy() == ego["lane_id"].to_numpy()).mean() > 0.9
    assert sset.scenarios.groupby("map")["split"].nunique().max() == 1
