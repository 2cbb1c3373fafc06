"""The INTERACTION reader on recordings written from the published layout (a Lanelet2 map and
``vehicle_tracks_NNN.csv``): lanes from lanelet membership, a merge from a lane that ends
counted as its own kind, both driving directions, a track off the map reported, inputs that do
not move when the future does, corrupted files, and ``arnp import`` -> train -> evaluate."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

pytest.importorskip("lanelet2")
pytest.importorskip("commonroad")

from end_to_end import train_and_evaluate  # noqa: E402
from interaction_fixtures import LOCATION, Y1, Y2, W, write_dataset  # noqa: E402
from task_mutants import LateInputs  # noqa: E402

from arnp_pyro.cli import main  # noqa: E402
from arnp_pyro.data import TaskSet, detect_format, load_any  # noqa: E402
from arnp_pyro.data.readers.interaction import read_interaction  # noqa: E402
from arnp_pyro.data.schema import SchemaError  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("interaction"))


def _ego(sset, vid):
    sc = sset.scenarios[sset.scenarios["ego_vehicle_id"] == vid]
    assert len(sc) == 1, (vid, sc)
    return sc.iloc[0]


def test_lanes_changes_and_a_merge_from_the_map(dataset):
    sset, rep = read_interaction(dataset, split_seed=None)
    assert (rep.vehicles, rep.lane_changes_kept, rep.merges, rep.keeps) == (6, 2, 1, 3)
    assert rep.vehicles_off_lanes == 1 and 6 not in set(sset.scenarios["ego_vehicle_id"])
    change, merge = _ego(sset, 2), _ego(sset, 3)
    assert (change["kind"], change["origin_lane"], change["target_lane"]) == ("left", 2, 1)
    assert (merge["kind"], merge["origin_lane"], merge["target_lane"]) == ("left", 3, 2)
    assert merge["merge"] and not change["merge"]  # out of the lane that ends at 200 m
    assert change["lane_width"] == pytest.approx(W)
    tr = sset.tracks
    e = tr[tr["is_ego"] & (tr["scenario_id"] == change["scenario_id"])].sort_values("t")
    # x from lane 1's left bound (map y = 0): lane k's centre at (k - 0.5) * 3.5 m
    assert e["x"].iloc[0] == pytest.approx(-Y2, abs=1e-3)
    assert e["x"].iloc[-1] == pytest.approx(-Y1, abs=1e-3)
    assert np.allclose(np.diff(e["t"]), 0.1) and (e["vy"] > 23.9).all()  # 10 Hz, along travel
    assert e.loc[e["lane_id"] == 1, "t"].min() == pytest.approx(0.0)  # t = 0: on the new lane
    other = _ego(sset, 5)  # the other direction: its own road, numbered from its own left
    assert other["map"].endswith("-opposite") and other["origin_lane"] == 1
    o = tr[tr["is_ego"] & (tr["scenario_id"] == other["scenario_id"])]
    assert np.allclose(o["x"], 0.5 * W, atol=1e-3) and (np.diff(o["y"]) > 0).all()
    assert set(tr.loc[tr["scenario_id"] == change["scenario_id"], "agent_id"]) >= {1, 2, 4}
    assert 5 not in set(tr.loc[tr["scenario_id"] == change["scenario_id"], "agent_id"])
    assert rep.velocity_check["rms_vx"] < 0.1 and rep.velocity_check["rms_vy"] < 0.1


def test_the_format_is_detected_and_load_any_reads_it(dataset):
    folder = dataset / "recorded_trackfiles" / LOCATION
    for p in (dataset, folder, folder / "vehicle_tracks_000.csv"):
        assert detect_format(p) == "interaction"
    assert len(load_any(folder)) == 5


def _moved_after(seconds: float):
    """An edit: vehicle 2's rows after ``seconds`` pushed 1.5 m sideways (its future moved)."""

    def edit(tab):
        late = (tab["track_id"] == 2) & (tab["timestamp_ms"] > (seconds * 10 + 1) * 100 + 1)
        tab.loc[late, "y"] -= 1.5
        return tab

    return edit


@pytest.mark.parametrize("cls", [TaskSet, LateInputs])
def test_inputs_before_a_change_of_the_future_do_not_move(tmp_path, cls):
    """Counterfactual on the raw files: vehicle 2's rows after 9 s of its track moved (after
    its change; the project's clock runs 0.1 s ahead, frames from 1); the inputs of every
    forecast made up to 9 s are the same. The mutant that reads a later frame is caught."""
    base = read_interaction(write_dataset(tmp_path / "a"), split_seed=None)[0]
    moved = read_interaction(write_dataset(tmp_path / "b", edit=_moved_after(9.0)),
                             split_seed=None)[0]  # fmt: skip
    sid = _ego(base, 2)["scenario_id"]
    assert sid == _ego(moved, 2)["scenario_id"]
    ref = int(_ego(base, 2)["reference_frame_id"])  # t = 0 at ref * 0.1 s
    a, b = cls(base.subset([sid])), cls(moved.subset([sid]))
    t = a.tensors.t[0]
    keep = [(m, k) for m, k in a.eval_pairs if ref * 0.1 + float(t[k]) <= 9.0 + 1e-9]
    assert keep and a.eval_pairs == b.eval_pairs
    ba, bb = a.batch(keep), b.batch(keep)
    same = torch.equal(ba.xc, bb.xc) and torch.equal(ba.yc, bb.yc) and torch.equal(ba.xt, bb.xt)
    assert same == (cls is TaskSet)
    later = [(m, k) for m, k in a.eval_pairs if ref * 0.1 + float(t[k]) >= 10.0]
    assert not torch.equal(a.batch(later).yc, b.batch(later).yc)  # the edit reached the set


def test_corrupted_recordings_give_one_line_naming_the_file(tmp_path, capsys):
    cases = {
        "missing": (lambda t: t.drop(columns=["psi_rad"]), "missing column(s) ['psi_rad']"),
        "nan": (lambda t: t.assign(x=t["x"].where(t.index != 7)), "column 'x' row 9"),
        "order": (lambda t: t.iloc[[1, 0, *range(2, len(t))]], "frames of track 1 out of order"),
    }
    for name, (edit, msg) in cases.items():
        root = write_dataset(tmp_path / name, edit=edit)
        out = tmp_path / f"out-{name}"
        assert main(["import", "--input", str(root), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0] and "vehicle_tracks_000.csv" in err[0], (name, err)
        assert not out.exists()  # nothing half-written
    root = write_dataset(tmp_path / "nomap")
    (root / "maps" / f"{LOCATION}.osm").unlink()
    assert main(["import", "--input", str(root), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"no Lanelet2 map {LOCATION}.osm" in err[0]
    (root / "maps" / f"{LOCATION}.osm").write_text("<osm version='0.6'></osm>")
    with pytest.raises(SchemaError, match="the map has no lanelet"):
        read_interaction(root)


def test_a_map_elsewhere_is_named_with_map(dataset, tmp_path, capsys):
    folder = tmp_path / "tracks"
    folder.mkdir()
    src = dataset / "recorded_trackfiles" / LOCATION / "vehicle_tracks_000.csv"
    (folder / "vehicle_tracks_000.csv").write_bytes(src.read_bytes())
    osm = dataset / "maps" / f"{LOCATION}.osm"
    out = tmp_path / "set"
    assert main(["import", "--input", str(folder), "--out", str(out), "--map", str(osm)]) == 0
    assert "(interaction)" in capsys.readouterr().out
    assert json.loads((out / "meta.json").read_text())["report"]["merges"] == 1


def test_import_train_and_evaluate_end_to_end(tmp_path):
    """A 320 s recording (20 repeats of the vehicles, split by 96 s blocks), imported, a model
    trained a few steps and evaluated on it."""
    src = write_dataset(tmp_path / "interaction", repeats=20)
    data = tmp_path / "set"
    assert main(["import", "--input", str(src), "--out", str(data)]) == 0
    sc = pd.read_parquet(data / "scenarios.parquet")
    assert set(sc["split"]) == {"train", "val", "test"}
    assert sc.groupby("block")["split"].nunique().eq(1).all()  # a block in one split
    assert int(sc["merge"].sum()) > 0
    m = train_and_evaluate(data, tmp_path)
    assert np.isfinite(m["protocols"]["causal"]["models"]["arnp"]["per_horizon"]["3"]["nll"])
