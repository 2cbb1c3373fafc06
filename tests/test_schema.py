import numpy as np
import pandas as pd
import pytest

from arnp_pyro.data import ScenarioSet, SchemaError
from arnp_pyro.data.schema import validate_frames


def test_save_load_roundtrip(small_sim, tmp_path):
    small_sim.save(tmp_path / "set")
    back = ScenarioSet.load(tmp_path / "set")
    pd.testing.assert_frame_equal(back.frames, small_sim.frames)
    assert list(back.scenarios["scenario_id"]) == list(small_sim.scenarios["scenario_id"])
    assert not list(tmp_path.glob(".set*")), "temporary folder left behind"


def test_every_role_every_frame(small_sim):
    counts = small_sim.frames.groupby(["scenario_id", "role"], observed=True).size()
    assert (counts == 201).all()
    absent = small_sim.frames[~small_sim.frames["present"]]
    assert (absent[["x", "y", "vx", "vy"]].to_numpy() == 0).all()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda f: f.drop(columns=["vx"]), r"missing column\(s\) \['vx'\]"),
        (lambda f: f.assign(x=f["x"].where(f.index != 5, np.nan)), r"column 'x' row 5"),
        (lambda f: f.assign(y=f["y"].where(f.index != 9, np.inf)), r"column 'y' row 9"),
        (lambda f: pd.concat([f, f.iloc[[3]]], ignore_index=True), "duplicate"),
        (
            lambda f: f.assign(role=f["role"].astype(str).where(f.index != 2, "passenger")),
            "unknown value",
        ),
    ],
)
def test_bad_frames_are_refused_with_file_and_column(small_sim, mutate, match):
    bad = mutate(small_sim.frames.copy())
    with pytest.raises(SchemaError, match=match) as ei:
        validate_frames(bad, source="bad.parquet")
    assert "bad.parquet" in str(ei.value)


def test_out_of_order_times_refused(small_sim):
    f = small_sim.frames.copy()
    f.loc[f.index[10], "t"] = f.loc[f.index[8], "t"]
    with pytest.raises(SchemaError, match="out of order"):
        validate_frames(f, source="x")


def test_truncated_parquet_refused(small_sim, tmp_path):
    small_sim.save(tmp_path / "set")
    p = tmp_path / "set" / "frames.parquet"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(SchemaError, match="frames.parquet"):
        ScenarioSet.load(tmp_path / "set")


def test_split_by_scenario_is_deterministic(small_sim):
    a = small_sim.with_split(seed=3).scenarios.set_index("scenario_id")["split"]
    b = small_sim.with_split(seed=3).scenarios.set_index("scenario_id")["split"]
    c = small_sim.with_split(seed=4).scenarios.set_index("scenario_id")["split"]
    assert (a == b).all() and not (a == c).all()
    assert set(a) == {"train", "val", "test"}
    s = small_sim.with_split(seed=3)
    tr, te = s.split("train"), s.split("test")
    assert not set(tr.frames["scenario_id"]) & set(te.frames["scenario_id"])
