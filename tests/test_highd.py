"""The highD reader on recordings written from the published column layout: lanes and lane
changes from the lane ids on both carriageways, the road frame, causal 10 Hz, inputs that do not
move when the future does, corrupted files, and ``arnp import`` end to end."""

import json

import numpy as np
import pandas as pd
import pytest
import torch
from end_to_end import train_and_evaluate
from highd_fixtures import RATE, write_recording
from task_mutants import LateInputs

from arnp_pyro.cli import main
from arnp_pyro.data import TaskSet, detect_format, load_any
from arnp_pyro.data.readers.highd import read_highd
from arnp_pyro.data.schema import SchemaError


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("highd"))


def _by_kind(sset):
    return {k: sset.scenarios.loc[sset.scenarios["kind"] == k, "scenario_id"].tolist()
            for k in ("left", "right", "keep")}  # fmt: skip


def test_lane_changes_on_both_carriageways_in_the_drivers_frame(recording):
    sset, rep = read_highd(recording)
    kinds = _by_kind(sset)
    assert len(kinds["left"]) == len(kinds["right"]) == 1 and len(kinds["keep"]) == 3
    assert (rep.lane_changes_left, rep.lane_changes_right, rep.keeps) == (1, 1, 3)
    assert rep.lane_id_disagreements == 0
    sc = sset.scenarios.set_index("scenario_id")
    left, right = kinds["left"][0], kinds["right"][0]
    assert (sc.at[left, "origin_lane"], sc.at[left, "target_lane"]) == (3, 2)
    assert (sc.at[right, "origin_lane"], sc.at[right, "target_lane"]) == (1, 2)
    assert sc.at[left, "lane_width"] == pytest.approx(3.5)
    tr = sset.tracks
    for sid, lane0, lane1 in ((left, 3, 2), (right, 1, 2)):
        e = tr[tr["is_ego"] & (tr["scenario_id"] == sid)].sort_values("t")
        # x from the carriageway's left marking: lane k's centre at (k - 0.5) * 3.5 m
        assert e["x"].iloc[0] == pytest.approx((lane0 - 0.5) * 3.5, abs=1e-6)
        assert e["x"].iloc[-1] == pytest.approx((lane1 - 0.5) * 3.5, abs=1e-6)
        assert (np.diff(e["y"]) > 0).all() and (e["vy"] > 0).all()  # along the travel
        moving = e["vx"].abs() > 0.1
        assert np.sign(e.loc[moving, "vx"]).eq(-1 if sid == left else 1).all()
        first_new = e.loc[e["lane_id"] == lane1, "t"].min()
        assert first_new == pytest.approx(0.0)  # t = 0: the first frame on the new lane
        assert np.allclose(np.diff(e["t"]), 0.1)  # 10 Hz
    ids = tr.groupby("scenario_id")["agent_id"].unique()
    assert sorted(ids[left]) == [1, 2, 3]  # the ego and both vehicles beside its change
    assert sorted(ids[right]) == [4, 5]  # the other carriageway is another road


def test_the_format_is_detected_and_load_any_reads_it(recording):
    assert detect_format(recording) == "highd"
    assert detect_format(recording / "01_tracks.csv") == "highd"
    assert len(load_any(recording)) == 5


def _pushed_after(seconds: float):
    """An edit: vehicle 1's image y after ``seconds`` pushed 1.5 m down (its future moved)."""

    def edit(tr):
        late = (tr["id"] == 1) & (tr["frame"] > seconds * RATE + 1)
        tr.loc[late, "y"] += 1.5
        tr.loc[late, "laneId"] = 8
        return tr

    return edit


@pytest.mark.parametrize("cls", [TaskSet, LateInputs])
def test_inputs_before_a_change_of_the_future_do_not_move(tmp_path, cls):
    """Counterfactual on the raw files: vehicle 1's recorded rows after 5.5 s moved; the inputs
    of every forecast made up to 5 s (before the 10 Hz frames the change reaches) are the
    same. The mutant that reads a later frame is caught."""
    base = read_highd(write_recording(tmp_path / "a"))[0]
    moved = read_highd(write_recording(tmp_path / "b", edit=_pushed_after(5.5)))[0]
    sid = next(s for s in base.scenarios["scenario_id"] if s.startswith("highd-01-d2-2-"))
    ref = int(sid.split("-")[4])  # its reference frame (10 Hz): t = 0 at ref * 0.1 s
    a, b = cls(base.subset([sid])), cls(moved.subset([sid]))
    t = a.tensors.t[0]
    keep = [(m, k) for m, k in a.eval_pairs if ref * 0.1 + float(t[k]) <= 5.5 - 0.5 + 1e-9]
    assert keep and a.eval_pairs == b.eval_pairs
    ba, bb = a.batch(keep), b.batch(keep)
    same = torch.equal(ba.xc, bb.xc) and torch.equal(ba.yc, bb.yc) and torch.equal(ba.xt, bb.xt)
    assert same == (cls is TaskSet)


def _corrupt(tmp_path, edit, name="c"):
    return write_recording(tmp_path / name, edit=edit)


def test_corrupted_recordings_give_one_line_naming_the_file(tmp_path, capsys):
    cases = {
        "missing": (
            lambda t: t.drop(columns=["laneId"]),
            "01_tracks.csv: missing column(s) ['laneId']",
        ),  # fmt: skip
        "nan": (lambda t: t.assign(x=t["x"].where(t.index != 7)), "column 'x' row 9"),
        "order": (lambda t: t.iloc[[1, 0, *range(2, len(t))]], "frames of vehicle 1 out of order"),
    }
    for name, (edit, msg) in cases.items():
        folder = _corrupt(tmp_path, edit, name)
        out = tmp_path / f"out-{name}"
        assert main(["import", "--input", str(folder), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0] and "01_tracks.csv" in err[0], (name, err)
        assert not out.exists()  # nothing half-written


def test_a_vehicle_against_its_direction_is_dropped_and_reported(tmp_path):
    def backwards(tr):
        one = tr["id"] == 5
        tr.loc[one, "x"] = tr.loc[one, "x"].to_numpy()[::-1]
        tr.loc[one, "xVelocity"] *= -1
        return tr

    sset, rep = read_highd(_corrupt(tmp_path, backwards))
    assert rep.vehicles_against_direction == 1
    assert 5 not in set(sset.tracks["agent_id"])


def test_arnp_import_writes_the_set_and_its_report(recording, tmp_path, capsys):
    out = tmp_path / "set"
    assert main(["import", "--input", str(recording), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "lane_changes_left" in printed and "(highd)" in printed
    meta = json.loads((out / "meta.json").read_text())
    assert meta["report"]["lane_changes_kept"] == 2
    assert main(["import", "--input", str(recording), "--out", str(tmp_path / "x"),
                 "--format", "commonroad"]) == 2  # fmt: skip
    assert "--format commonroad, but it reads as highd" in capsys.readouterr().err
    bad = pd.DataFrame({"a": [1]})
    bad.to_csv(tmp_path / "lonely_tracks.csv", index=False)
    with pytest.raises(SchemaError):
        read_highd(tmp_path / "lonely_tracks.csv")


def test_import_train_and_evaluate_end_to_end(tmp_path):
    """Six recordings (split by recording), imported, a model trained a few steps and
    evaluated on them."""
    src = tmp_path / "highd"
    for rid in ("01", "02", "03", "04", "05", "06"):
        write_recording(src, rid)
    data = tmp_path / "set"
    assert main(["import", "--input", str(src), "--out", str(data)]) == 0
    sc = pd.read_parquet(data / "scenarios.parquet")
    assert sc.groupby("recording")["split"].nunique().eq(1).all()  # a recording in one split
    m = train_and_evaluate(data, tmp_path)
    assert np.isfinite(m["protocols"]["causal"]["models"]["arnp"]["per_horizon"]["3"]["nll"])


def test_chunked_and_streamed_reads_give_the_same_set(tmp_path):
    """Tracks files read 37 rows at a time (vehicles cut across chunks) and the scenarios
    written part by part (``import_highd``, two scenarios a part) give the set read at once;
    an error in a later chunk still names its file row."""
    from arnp_pyro.data import ScenarioSet
    from arnp_pyro.data.readers.highd import import_highd

    src = tmp_path / "highd"
    for rid in ("01", "02", "03", "04"):
        write_recording(src, rid)
    whole, _ = read_highd(src)
    chunked, _ = read_highd(src, chunk_rows=37)
    import_highd(src, tmp_path / "set", chunk_rows=37, part_size=2)
    streamed = ScenarioSet.load(tmp_path / "set")
    for other in (chunked, streamed):
        pd.testing.assert_frame_equal(whole.tracks.reset_index(drop=True),
                                      other.tracks.reset_index(drop=True))  # fmt: skip
        pd.testing.assert_frame_equal(whole.scenarios, other.scenarios, check_dtype=False)
    assert streamed.meta["report"] == chunked.meta["report"]
    bad = write_recording(
        tmp_path / "bad", edit=lambda t: t.assign(x=t["x"].where(t.index != 1000))
    )
    with pytest.raises(SchemaError, match=r"01_tracks.csv: column 'x' row 1002:"):
        read_highd(bad, chunk_rows=37)
    order = [*range(36), 37, 36, *range(38, 2000)]  # rows 36 and 37 of vehicle 1 swapped
    swap = write_recording(tmp_path / "swap", edit=lambda t: t.iloc[order])
    with pytest.raises(SchemaError, match=r"row 39: frames of vehicle 1 out of order"):
        read_highd(swap, chunk_rows=37)
    assert not (tmp_path / "set2").exists()
    with pytest.raises(SchemaError):
        import_highd(bad, tmp_path / "set2", chunk_rows=37)
    assert not (tmp_path / "set2").exists()  # nothing half-written
