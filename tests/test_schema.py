import json

import numpy as np
import pandas as pd
import pytest

from arnp_pyro.data import ScenarioSet, SchemaError
from arnp_pyro.data.scenario_set import ScenarioFolder, ScenarioWriter
from arnp_pyro.data.schema import (
    SCHEMA_VERSION,
    TRACK_COLUMNS,
    causal_diff,
    scenario_row,
    validate_scenarios,
    validate_tracks,
)


def test_save_load_roundtrip(small_sim, tmp_path):
    small_sim.save(tmp_path / "set")
    back = ScenarioSet.load(tmp_path / "set")
    pd.testing.assert_frame_equal(back.tracks, small_sim.tracks)
    assert list(back.scenarios["scenario_id"]) == list(small_sim.scenarios["scenario_id"])
    assert json.loads((tmp_path / "set" / "meta.json").read_text())["schema_version"] == 2
    assert not list(tmp_path.glob(".set*")), "temporary folder left behind"


def test_tracks_are_validated_once_and_not_again_for_what_is_made_of_whole_scenarios(
    small_sim, tmp_path, monkeypatch
):
    """Reading a saved set validates its tracks once (naming the file); a new split, a split's
    subset and the ego alone take whole scenarios or agents of validated tracks and do not
    validate them again, and they are the tables a full validation gives."""
    from arnp_pyro.data import scenario_set as schema  # where the set validates its tracks

    small_sim.save(tmp_path / "s")
    shuffled = small_sim.tracks.sample(frac=1.0, random_state=1)  # a file out of key order
    shuffled.to_parquet(tmp_path / "s" / "tracks.parquet", index=False)
    calls = []
    real = schema.validate_tracks
    monkeypatch.setattr(
        schema, "validate_tracks", lambda t, src=None: calls.append(src) or real(t, src)
    )
    loaded = ScenarioSet.load(tmp_path / "s")
    assert calls == [tmp_path / "s" / "tracks.parquet"]
    pd.testing.assert_frame_equal(loaded.tracks, small_sim.tracks)  # the validated table
    made = [loaded.with_split(seed=3), loaded.with_split(seed=3).split("train"), loaded.ego_only()]
    made.append(made[1].where(kind=("left", "right")))
    assert len(calls) == 1
    monkeypatch.setattr(schema, "validate_tracks", real)
    for s in made:
        full = ScenarioSet(s.tracks.sample(frac=1.0, random_state=0), s.scenarios, s.meta)
        pd.testing.assert_frame_equal(s.tracks, full.tracks)
        pd.testing.assert_frame_equal(s.scenarios, full.scenarios)
    assert made[2].tracks["is_ego"].all() and len(made[1]) < len(loaded)


def test_written_part_by_part_and_read_part_by_part(small_sim, tmp_path):
    """A set written in parts (ScenarioWriter) is the set saved whole; read in parts
    (ScenarioFolder) each part is the subset of its scenarios, in the order asked."""
    ids = list(small_sim.scenarios["scenario_id"])
    with ScenarioWriter(tmp_path / "w", {"note": 1}) as w:
        for lo in range(0, len(ids), 5):
            w.write(small_sim.subset(ids[lo : lo + 5]))
    back = ScenarioSet.load(tmp_path / "w")
    pd.testing.assert_frame_equal(back.tracks, small_sim.tracks)
    pd.testing.assert_frame_equal(back.scenarios, small_sim.scenarios)
    assert back.meta == {"note": 1, "schema_version": SCHEMA_VERSION}
    f = ScenarioFolder(tmp_path / "w")
    assert len(f) == len(ids) and f.has_neighbours and not f.fixed_roles
    asked = ids[::-2]
    parts = list(f.parts(4, asked))
    assert [len(p) for p in parts] == [4, 2]
    for p, lo in zip(parts, (0, 4), strict=True):
        want = small_sim.subset(asked[lo : lo + 4])
        pd.testing.assert_frame_equal(p.tracks, want.tracks)
        pd.testing.assert_frame_equal(p.scenarios, want.scenarios)
    pd.testing.assert_frame_equal(f.load().tracks, small_sim.tracks)


def test_a_part_reads_only_the_row_groups_that_hold_its_scenarios(small_sim, tmp_path):
    """Read part by part, a file in key order is read about once (time linear in the size)."""
    ids = list(small_sim.scenarios["scenario_id"])
    with ScenarioWriter(tmp_path / "w") as w:
        for lo in range(0, len(ids), 3):  # one row group per part written
            w.write(small_sim.subset(ids[lo : lo + 3]))
    f = ScenarioFolder(tmp_path / "w")
    read, real = [], f._tracks.read_row_groups
    f._tracks.read_row_groups = lambda groups: read.append(list(groups)) or real(groups)
    parts = list(f.parts(3))
    assert read == [[0], [1], [2], [3]] and sum(len(p) for p in parts) == len(ids)
    read.clear()
    assert [len(p) for p in f.parts(2, [ids[0], ids[11]])] == [2] and read == [[0, 3]]


def test_writer_refuses_a_scenario_twice_and_leaves_nothing_when_interrupted(small_sim, tmp_path):
    one = small_sim.subset(list(small_sim.scenarios["scenario_id"])[:2])
    with pytest.raises(SchemaError, match="written twice"):
        with ScenarioWriter(tmp_path / "w") as w:
            w.write(one)
            w.write(one)
    with pytest.raises(KeyboardInterrupt):
        with ScenarioWriter(tmp_path / "w") as w:
            w.write(one)
            raise KeyboardInterrupt
    assert not list(tmp_path.iterdir()), "a half-written set or its temporary folder is left"
    with pytest.raises(SchemaError, match="no part was written"):
        with ScenarioWriter(tmp_path / "w"):
            pass
    assert not list(tmp_path.iterdir())


def test_folder_refuses_a_tracks_file_without_a_column(small_sim, tmp_path):
    small_sim.save(tmp_path / "s")
    p = tmp_path / "s" / "tracks.parquet"
    pd.read_parquet(p).drop(columns=["lane_id"]).to_parquet(p, index=False)
    with pytest.raises(SchemaError, match=r"tracks.parquet: missing column\(s\) \['lane_id'\]"):
        ScenarioFolder(tmp_path / "s")


def test_tracks_hold_the_ego_and_the_three_lanes(small_sim):
    tr = small_sim.tracks
    for sid, g in tr.groupby("scenario_id"):
        ego = g[g["is_ego"]]
        assert len(ego) == 201 and ego["agent_id"].nunique() == 1
        others = g[~g["is_ego"]]
        sc = small_sim.scenarios.set_index("scenario_id").loc[sid]
        lanes = set(others["lane_id"].unique())
        own = int(sc["origin_lane"])
        # the ego's lane and every adjacent lane the road has are populated
        expected = {ln for ln in (own - 1, own, own + 1) if 1 <= ln <= sc["n_lanes"]}
        assert expected - {own} <= lanes, (sid, lanes, expected)


def _valid_tracks():
    t = np.round(np.arange(0, 30) * 0.1, 6)
    ego = pd.DataFrame(
        {
            "scenario_id": "s",
            "agent_id": 1,
            "is_ego": True,
            "frame": np.arange(30),
            "t": t,
            "x": 5.5,
            "y": 8 * t,
            "vx": 0.0,
            "vy": 8.0,
            "ax": 0.0,
            "ay": 0.0,
            "length": 4.5,
            "width": 1.8,
            "lane_id": 2,
        }
    )
    other = ego.assign(agent_id=2, is_ego=False, y=8 * t + 20).iloc[5:25]
    return pd.concat([ego, other], ignore_index=True)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda f: f.drop(columns=["vx"]), r"missing column\(s\) \['vx'\]"),
        (lambda f: f.assign(x=f["x"].where(f.index != 5, np.nan)), r"column 'x' row 5"),
        (lambda f: f.assign(y=f["y"].where(f.index != 9, np.inf)), r"column 'y' row 9"),
        (lambda f: f.assign(vy=f["vy"].astype(object).where(f.index != 3, "fast")), "'vy' row 3"),
        (lambda f: f.assign(frame=f["frame"].where(f.index != 4, 4.5)), "'frame' row 4"),
        (lambda f: pd.concat([f, f.iloc[[3]]], ignore_index=True), "duplicate"),
        # a duplicate next to its twin, the rest in order: the in-order fast path must see it
        (
            lambda f: pd.concat([f.iloc[:4], f.iloc[[3]], f.iloc[4:]], ignore_index=True),
            "duplicate",
        ),
        (lambda f: f.assign(is_ego=False), "has no ego"),
        (lambda f: f.assign(is_ego=True), "more than one ego"),
        (lambda f: f.drop(index=[7]), "ego of scenario 's' is missing at some frames"),
        (lambda f: f.assign(role="ego").drop(columns=["agent_id"]), "version-1 frames table"),
    ],
)
def test_bad_tracks_are_refused_with_file_and_column(mutate, match):
    bad = mutate(_valid_tracks())
    with pytest.raises(SchemaError, match=match) as ei:
        validate_tracks(bad, source="bad.parquet")
    assert "bad.parquet" in str(ei.value)


_EGO_AND_FRAME_FAULTS = [
    (lambda f: f.assign(is_ego=False), "scenario .* has no ego"),
    (lambda f: f.assign(is_ego=True), "scenario .* has more than one ego agent"),
    (lambda f: f.assign(is_ego=f["is_ego"] & (f.index != 3)), "agent 1 of scenario .* is the ego"),
    (lambda f: f.drop(index=[7]), "the ego of scenario .* is missing at some frames"),
    (lambda f: f.assign(t=f["t"] + 0.01 * (f.index == 30)), "frame 5 of scenario .* has several"),
]


@pytest.mark.parametrize("fault, match", _EGO_AND_FRAME_FAULTS)
def test_the_first_scenario_with_an_ego_or_frame_fault_is_named(fault, match):
    """Each fault of the egos or the frames, in scenarios 'b' and 'c' of 'a'..'d' (rows in
    key order, and shuffled): the error names 'b', the first, and says what is wrong."""
    f = _valid_tracks()
    parts = {s: f.assign(scenario_id=s) for s in "abcd"}
    parts["b"], parts["c"] = fault(parts["b"]), fault(parts["c"])
    table = pd.concat(parts.values(), ignore_index=True)
    for rows in (table, table.sample(frac=1.0, random_state=1)):
        with pytest.raises(SchemaError, match=match.replace(".*", "'b'")):
            validate_tracks(rows, source="t.parquet")
    validate_tracks(pd.concat([f.assign(scenario_id=s) for s in "abcd"]))  # unbroken: valid


def test_tracks_in_any_row_order_validate_to_the_same_table(small_sim):
    """Rows already in key order skip the sort; shuffled rows are sorted: the same table."""
    tr = small_sim.tracks
    shuffled = tr.sample(frac=1.0, random_state=0)
    pd.testing.assert_frame_equal(validate_tracks(shuffled), validate_tracks(tr))
    pd.testing.assert_frame_equal(validate_tracks(tr), tr)
    # one scenario's block moved to the front: each block is in order, the table is not
    sids = tr["scenario_id"].unique()
    moved = pd.concat([tr[tr["scenario_id"] == sids[-1]], tr[tr["scenario_id"] != sids[-1]]])
    pd.testing.assert_frame_equal(validate_tracks(moved), tr)


def test_out_of_order_times_refused():
    f = _valid_tracks()
    f.loc[10, "t"] = f.loc[8, "t"]
    with pytest.raises(SchemaError, match="out of order"):
        validate_tracks(f, source="x")


def test_scenario_kind_must_fit_its_lanes(small_sim):
    sc = small_sim.scenarios.copy()
    i = int(np.flatnonzero(sc["kind"] == "left")[0])
    sc.loc[i, "kind"] = "right"
    with pytest.raises(SchemaError, match="does not fit origin_lane"):
        validate_scenarios(sc, source="s.parquet")
    sc.loc[i, "kind"] = "merge"
    with pytest.raises(SchemaError, match="column 'kind'"):
        validate_scenarios(sc, source="s.parquet")


def test_truncated_parquet_refused(small_sim, tmp_path):
    small_sim.save(tmp_path / "set")
    p = tmp_path / "set" / "tracks.parquet"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(SchemaError, match="cannot read Parquet"):
        ScenarioSet.load(tmp_path / "set")


def test_version_1_sets_are_refused_with_how_to_regenerate(small_sim, tmp_path):
    d = tmp_path / "old"
    d.mkdir()
    pd.DataFrame({"scenario_id": ["a"], "role": ["ego"]}).to_parquet(d / "frames.parquet")
    pd.DataFrame({"scenario_id": ["a"], "direction": ["left"]}).to_parquet(d / "scenarios.parquet")
    with pytest.raises(SchemaError, match=r"schema version 1.*arnp simulate"):
        ScenarioSet.load(d)
    small_sim.save(tmp_path / "new")
    meta = tmp_path / "new" / "meta.json"
    meta.write_text(json.dumps({"schema_version": 1}))
    with pytest.raises(SchemaError, match=f"schema_version 1, this version reads {SCHEMA_VERSION}"):
        ScenarioSet.load(tmp_path / "new")


def test_split_by_scenario_is_deterministic(small_sim):
    a = small_sim.with_split(seed=3).scenarios.set_index("scenario_id")["split"]
    b = small_sim.with_split(seed=3).scenarios.set_index("scenario_id")["split"]
    c = small_sim.with_split(seed=4).scenarios.set_index("scenario_id")["split"]
    assert (a == b).all() and not (a == c).all()
    assert set(a) == {"train", "val", "test"}
    s = small_sim.with_split(seed=3)
    tr, te = s.split("train"), s.split("test")
    assert not set(tr.tracks["scenario_id"]) & set(te.tracks["scenario_id"])


def test_a_split_is_kept_where_it_has_what_is_needed_and_assigned_where_not(small_sim):
    from arnp_pyro.data import split_where_missing

    split = small_sim.with_split(seed=3)
    assert split_where_missing(split, seed=5) is split  # train, val and test: kept
    sc = split.scenarios.copy()
    sc["split"] = sc["split"].replace({"test": "val"})  # train and val only
    two = ScenarioSet(split.tracks, sc, dict(split.meta), split.source)
    assert split_where_missing(two, seed=5, needs=("train", "val")) is two
    again = split_where_missing(two, seed=5)  # a test split is needed: split by scenario again
    want = small_sim.with_split(seed=5).scenarios["split"]
    assert (again.scenarios["split"] == want).all()
    assert "assigned: by scenario, seed 5" in repr(again)
    bare = split_where_missing(small_sim, seed=5, needs=("train", "val"))
    assert (bare.scenarios["split"] == want).all()


def test_a_simulated_set_is_kept_in_its_cache_and_read_back(tmp_path, monkeypatch):
    import arnp_pyro.data as data

    first = data.load_or_simulate(None, 3, seed=2, cache_dir=tmp_path)
    assert (tmp_path / "sim-i80-v2-n3-s2" / "tracks.parquet").exists()
    monkeypatch.setattr(data, "simulate", lambda **kw: pytest.fail("simulated again"))
    back = data.load_or_simulate(None, 3, seed=2, cache_dir=tmp_path)
    pd.testing.assert_frame_equal(back.tracks, first.tracks)
    assert data.load_or_simulate(back, 3, seed=2) is back  # a set is taken as it is
    other = data.load_or_simulate(str(tmp_path / "sim-i80-v2-n3-s2"), 0, seed=9)
    assert set(other.scenarios["split"]) == {""}  # a path is read with no split added


def test_split_by_group_keeps_a_recording_together(small_sim):
    sc = small_sim.scenarios.copy()
    sc["recording"] = [f"file{i // 3}" for i in range(len(sc))]
    s = ScenarioSet(small_sim.tracks, sc).with_split(seed=1, group="recording")
    assert (s.scenarios.groupby("recording")["split"].nunique() == 1).all()


def test_causal_diff_uses_no_later_frame():
    x = np.cumsum(np.random.default_rng(0).normal(size=50))
    v = causal_diff(x)
    x2 = x.copy()
    x2[30:] += 100.0
    assert np.array_equal(causal_diff(x2)[:30], v[:30])
    assert v[10] == pytest.approx((x[10] - x[9]) / 0.1)


def test_stratified_group_split_spreads_the_lane_changes():
    """20 groups, the lane changes concentrated in 4 of them: a plain group split can put them
    all in train; the stratified one gives every split its share, groups still kept whole."""
    rows = []
    for g in range(20):
        n_change = 5 if g < 4 else 0
        for i in range(10):
            rows.append(
                {"scenario_id": f"g{g}-{i}", "kind": "left" if i < n_change else "keep", "map": g}
            )
    sc = pd.DataFrame([{**scenario_row(r["scenario_id"], r["kind"], "t", "t"), **r} for r in rows])
    tr = pd.DataFrame({c: 0.0 for c in TRACK_COLUMNS}, index=range(len(sc)))
    tr["scenario_id"], tr["is_ego"], tr["length"], tr["width"] = sc["scenario_id"], True, 4.5, 2
    s = ScenarioSet(tr, sc)
    for seed in range(5):
        out = s.with_split((0.5, 0.25, 0.25), seed=seed, group="map", stratify=True).scenarios
        assert (out.groupby("map")["split"].nunique() == 1).all()
        changes = out[out["kind"] != "keep"]["split"].value_counts()
        assert changes.get("train", 0) == 10 and changes.get("val", 0) == 5
        assert changes.get("test", 0) == 5
        counts = out["split"].value_counts()
        assert abs(counts["train"] - 100) <= 10 and abs(counts["test"] - 50) <= 10
