"""A data set in the agent-track schema of :mod:`arnp_pyro.data.schema`, in memory
(:class:`ScenarioSet`) and on disk (:class:`ScenarioFolder`, read in blocks;
:class:`ScenarioWriter`, written in parts), and the split that keeps vehicles apart.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .files import atomic_dir
from .schema import (
    REGENERATE,
    SCHEMA_VERSION,
    TRACK_COLUMNS,
    SchemaError,
    from_zero,
    validate_scenarios,
    validate_tracks,
    where_prefix,
)

__all__ = ["ScenarioSet", "ScenarioFolder", "ScenarioWriter", "keep_vehicles_apart", "split_labels"]


def _checked_folder(path: Path) -> dict:
    """The meta of a scenario-set folder of this schema version; a :class:`SchemaError` naming
    the file where it is not one."""
    if not path.is_dir():
        raise SchemaError(f"{path}: not a scenario-set folder (tracks.parquet, scenarios.parquet)")
    if (path / "frames.parquet").exists() and not (path / "tracks.parquet").exists():
        raise SchemaError(
            f"{path}: a scenario set of schema version 1 (frames.parquet with roles stored "
            "per frame); version 2 stores agent tracks and computes roles at t0, so " + REGENERATE
        )
    for name in ("tracks.parquet", "scenarios.parquet"):
        if not (path / name).exists():
            raise SchemaError(f"{path / name}: missing")
    meta = {}
    if (path / "meta.json").exists():
        try:
            meta = json.loads((path / "meta.json").read_text())
        except json.JSONDecodeError as e:
            raise SchemaError(f"{path / 'meta.json'}: not valid JSON ({e})") from e
    version = meta.get("schema_version", 1)
    if version != SCHEMA_VERSION:
        raise SchemaError(
            f"{path / 'meta.json'}: schema_version {version}, this version reads "
            f"{SCHEMA_VERSION}; " + REGENERATE
        )
    return meta


@dataclass
class ScenarioSet:
    """Tracks and scenario tables of a data set, validated on construction."""

    tracks: pd.DataFrame
    scenarios: pd.DataFrame
    meta: dict = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self):
        self.tracks = validate_tracks(self.tracks, self.source)
        self._check_scenarios()

    @classmethod
    def _of_valid_tracks(cls, tracks, scenarios, meta, source) -> ScenarioSet:
        """A set whose tracks are a validated tracks table, or whole scenarios or agents of one
        in its order (a subset, a new split, the ego alone, a file validated as it was read):
        the tracks are not validated again, the scenarios table is."""
        out = cls.__new__(cls)
        out.tracks = tracks if from_zero(tracks.index) else tracks.reset_index(drop=True)
        out.scenarios, out.meta, out.source = scenarios, dict(meta), source
        out._check_scenarios()
        return out

    def _check_scenarios(self) -> None:
        self.scenarios = validate_scenarios(self.scenarios, self.source)
        fs = set(self.tracks["scenario_id"].unique())
        ss = set(self.scenarios["scenario_id"])
        if fs != ss:
            extra = sorted(fs ^ ss)[:5]
            raise SchemaError(
                f"{where_prefix(self.source)}tracks and scenarios tables disagree on scenario ids "
                f"(e.g. {extra})"
            )
        self.meta = {**self.meta, "schema_version": SCHEMA_VERSION}

    def __len__(self) -> int:
        return len(self.scenarios)

    def __repr__(self) -> str:
        sc = self.scenarios
        kinds = sc["kind"].value_counts()
        kind = ", ".join(f"{int(kinds.get(k, 0))} {k}" for k in ("left", "right", "keep"))
        splits = sc.loc[sc["split"].astype(str) != "", "split"].value_counts()
        if splits.empty:
            split = "no split (ScenarioSet.with_split assigns one)"
        else:
            order = [k for k in ("train", "val", "test") if k in splits]
            order += sorted(set(splits.index) - set(order))
            split = " / ".join(f"{k} {int(splits[k])}" for k in order)
            split += f" ({self.meta['split']})" if self.meta.get("split") else ""
        where = f" from {self.source}" if self.source else ""
        return f"ScenarioSet({len(sc)} scenarios{where}: {kind}; splits {split})"

    @property
    def has_neighbours(self) -> bool:
        return bool((~self.tracks["is_ego"]).any())

    @property
    def fixed_roles(self) -> bool:
        """True where the data set chose the neighbours itself (LC_NGSIM ``.mat``)."""
        return "fixed_role" in self.tracks.columns and bool((self.tracks["fixed_role"] != "").any())

    @property
    def ego(self) -> pd.DataFrame:
        return self.tracks[self.tracks["is_ego"]]

    def kind_counts(self) -> dict:
        return {k: int(v) for k, v in self.scenarios["kind"].value_counts().items()}

    def subset(self, scenario_ids) -> ScenarioSet:
        ids = [str(s) for s in scenario_ids]
        tr = self.tracks[self.tracks["scenario_id"].isin(set(ids))]
        sc = self.scenarios.set_index("scenario_id").loc[ids].reset_index()
        return ScenarioSet._of_valid_tracks(tr, sc, self.meta, self.source)

    def where(self, **columns) -> ScenarioSet:
        """The scenarios whose columns equal the given values (a value may be a tuple of them)."""
        m = np.ones(len(self.scenarios), bool)
        for col, v in columns.items():
            vals = v if isinstance(v, (tuple, list, set)) else (v,)
            m &= self.scenarios[col].isin(vals).to_numpy()
        if not m.any():
            raise SchemaError(f"{where_prefix(self.source)}no scenario with {columns}")
        return self.subset(self.scenarios.loc[m, "scenario_id"])

    def split(self, name: str) -> ScenarioSet:
        ids = self.scenarios.loc[self.scenarios["split"] == name, "scenario_id"]
        if len(ids) == 0:
            raise SchemaError(f"{where_prefix(self.source)}no scenario has split {name!r}")
        return self.subset(ids)

    def with_split(
        self, fractions=(0.7, 0.15, 0.15), seed: int = 0, group=None, stratify: bool = False
    ) -> ScenarioSet:
        """Assign train/val/test by scenario (never by frame), deterministic for ``seed``.

        ``group`` names a scenarios column whose values are kept together (e.g. the source file:
        vehicles of one recording share traffic). ``stratify`` (with ``group``): the groups, in
        the seed's order and those with the most lane changes first, each go to the split
        furthest below its share of lane changes (ties: of scenarios), so that a few groups
        holding most changes do not all land in one split.

        A set whose readers cut its recordings into blocks of time (a ``block`` column: MONA's
        and raw NGSIM's) is split by block, stratified, when no ``group`` is given. Split by
        block, the scenarios that share a vehicle with another split are then left out
        (:func:`keep_vehicles_apart`; its counts in ``meta["vehicles_apart"]``).
        """
        if group is None and "block" in self.scenarios.columns:
            group, stratify = "block", True
        sc = self.scenarios.copy()
        sc["split"] = split_labels(self.scenarios, fractions, seed, group, stratify)
        meta = dict(self.meta, split_seed=seed, split_fractions=list(fractions))
        meta.pop("split", None)  # a note of how an earlier split was made
        out = ScenarioSet._of_valid_tracks(self.tracks, sc, meta, self.source)
        if group == "block" and "recording" in sc.columns:
            out, counts = keep_vehicles_apart(out)
            out.meta["vehicles_apart"] = counts
        return out

    def ego_only(self) -> ScenarioSet:
        """The same scenarios with every other vehicle removed (an ego-only data set)."""
        tr = self.tracks[self.tracks["is_ego"]]
        meta = dict(self.meta, ego_only=True)
        return ScenarioSet._of_valid_tracks(tr, self.scenarios, meta, self.source)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the set as a folder, atomically (built under a temporary name, then renamed)."""
        path = Path(path)
        with atomic_dir(path) as tmp:
            self.tracks.to_parquet(tmp / "tracks.parquet", index=False)
            self.scenarios.to_parquet(tmp / "scenarios.parquet", index=False)
            (tmp / "meta.json").write_text(json.dumps(self.meta, indent=2, default=str))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ScenarioSet:
        path = Path(path)
        meta = _checked_folder(path)
        try:
            tracks = pd.read_parquet(path / "tracks.parquet")
            scen = pd.read_parquet(path / "scenarios.parquet")
        except Exception as e:  # pyarrow raises many types for a truncated file
            raise SchemaError(f"{path}: cannot read Parquet ({e})") from e
        scen = validate_scenarios(scen, path / "scenarios.parquet")
        tracks = validate_tracks(tracks, path / "tracks.parquet")  # once, naming the file
        return cls._of_valid_tracks(tracks, scen, meta, str(path))

    @classmethod
    def concat(cls, sets: list[ScenarioSet]) -> ScenarioSet:
        tracks = [s.tracks for s in sets]
        if any("fixed_role" in t.columns for t in tracks):
            tracks = [t if "fixed_role" in t.columns else t.assign(fixed_role="") for t in tracks]
        return cls(
            pd.concat(tracks, ignore_index=True),
            pd.concat([s.scenarios for s in sets], ignore_index=True),
            {"parts": [s.meta for s in sets]},
        )


def split_labels(
    scenarios: pd.DataFrame,
    fractions=(0.7, 0.15, 0.15),
    seed: int = 0,
    group=None,
    stratify: bool = False,
) -> pd.Series:
    """The train/val/test label of each row of a scenarios table, as
    :meth:`ScenarioSet.with_split` assigns them (``group`` kept together; ``stratify``: lane
    changes shared out first), from the table alone: a reader that writes its tracks part by
    part splits its scenarios at the end."""
    if len(fractions) != 3 or abs(sum(fractions) - 1) > 1e-6 or min(fractions) < 0:
        raise ValueError(f"fractions must be three non-negative numbers summing to 1: {fractions}")
    key = scenarios[group] if group else scenarios["scenario_id"]
    ids = np.array(sorted(key.astype(str).unique()))
    rng = np.random.default_rng(seed)
    rng.shuffle(ids)
    if stratify and group:
        lab = _stratified(scenarios, key.astype(str), ids, fractions)
    else:
        n = len(ids)
        n_tr = int(round(fractions[0] * n))
        n_va = int(round(fractions[1] * n))
        lab = {s: "train" for s in ids[:n_tr]}
        lab.update({s: "val" for s in ids[n_tr : n_tr + n_va]})
        lab.update({s: "test" for s in ids[n_tr + n_va :]})
    return key.astype(str).map(lab)


def _stratified(scenarios: pd.DataFrame, key: pd.Series, ids: np.ndarray, fractions) -> dict:
    change = (scenarios["kind"] != "keep").to_numpy()
    n_change = pd.Series(change).groupby(key.to_numpy()).sum()
    n_all = key.value_counts()
    order = sorted(ids, key=lambda g: -int(n_change.get(g, 0)))  # stable: seed order kept
    names = ("train", "val", "test")
    frac = np.asarray(fractions, float)
    have_c, have_n = np.zeros(3), np.zeros(3)
    lab = {}
    for g in order:
        c, n = float(n_change.get(g, 0)), float(n_all[g])
        tot_c, tot_n = have_c.sum() + c, have_n.sum() + n
        deficit = (frac * tot_c - have_c, frac * tot_n - have_n)
        j = max(range(3), key=lambda i: (deficit[0][i] if c else 0.0, deficit[1][i], frac[i]))
        lab[g] = names[j]
        have_c[j] += c
        have_n[j] += n
    return lab


class ScenarioFolder:
    """A saved scenario set read a part at a time, for sets larger than memory: its scenarios
    table and meta at once, its tracks ``size`` scenarios at a time (:meth:`parts`), each part a
    validated :class:`ScenarioSet`. A part's tracks are read with a filter on ``scenario_id``, so
    a file in key order (every saved or written set) is read once over all parts."""

    def __init__(self, path: str | os.PathLike):
        import pyarrow.parquet as pq

        self.path = Path(path)
        self.meta = _checked_folder(self.path)
        self.source = str(self.path)
        try:
            self.scenarios = pd.read_parquet(self.path / "scenarios.parquet")
            self._tracks = pq.ParquetFile(self.path / "tracks.parquet")
        except Exception as e:  # pyarrow raises many types for a truncated file
            raise SchemaError(f"{self.path}: cannot read Parquet ({e})") from e
        self.scenarios = validate_scenarios(self.scenarios, self.path / "scenarios.parquet")
        names = set(self._tracks.schema_arrow.names)
        missing = [c for c in TRACK_COLUMNS if c not in names]
        if missing:
            raise SchemaError(f"{self.path / 'tracks.parquet'}: missing column(s) {missing}; "
                              f"expected {list(TRACK_COLUMNS)}")  # fmt: skip
        self._has_fixed = "fixed_role" in names

    def __len__(self) -> int:
        return len(self.scenarios)

    @property
    def n_rows(self) -> int:
        """Rows of the tracks table."""
        return self._tracks.metadata.num_rows

    def _any(self, column: str, test) -> bool:
        for b in self._tracks.iter_batches(columns=[column], batch_size=1 << 20):
            if test(b.column(0)):
                return True
        return False

    @property
    def has_neighbours(self) -> bool:
        import pyarrow.compute as pc

        return self._any("is_ego", lambda c: pc.any(pc.invert(c)).as_py() or False)

    @property
    def fixed_roles(self) -> bool:
        import pyarrow.compute as pc

        return self._has_fixed and self._any(
            "fixed_role", lambda c: pc.any(pc.not_equal(c, "")).as_py() or False
        )

    def _id_ranges(self) -> list:
        """Per row group of the tracks file, its (lowest, highest) ``scenario_id`` from the
        file's statistics; None where the file gives none (that group is read for every
        part)."""
        import pyarrow as pa

        md = self._tracks.metadata
        j = self._tracks.schema_arrow.names.index("scenario_id")
        kind = self._tracks.schema_arrow.field(j).type
        if not (pa.types.is_string(kind) or pa.types.is_large_string(kind)):
            return [None] * md.num_row_groups  # ids that are not strings do not sort as text
        out = []
        for i in range(md.num_row_groups):
            st = md.row_group(i).column(j).statistics
            ok = st is not None and st.has_min_max
            out.append((str(st.min), str(st.max)) if ok else None)
        return out

    def parts(self, size: int = 512, ids=None):
        """The scenarios ``ids`` (default: all, in the scenarios table's order), ``size`` at a
        time, each part a :class:`ScenarioSet` with its tracks. A part reads only the row groups
        whose ``scenario_id`` range holds one of its ids, so a file in key order is read about
        once over all parts."""
        import pyarrow as pa
        import pyarrow.compute as pc

        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        sc = self.scenarios
        if ids is not None:
            sc = sc.set_index("scenario_id").loc[[str(s) for s in ids]].reset_index()
        where = self.path / "tracks.parquet"
        ranges = self._id_ranges()
        for lo in range(0, len(sc), size):
            part = sc.iloc[lo : lo + size].reset_index(drop=True)
            want = sorted(part["scenario_id"])

            groups = [i for i, r in enumerate(ranges) if _holds(want, r)]
            try:
                tr = self._tracks.read_row_groups(groups)
            except Exception as e:  # pyarrow raises many types for a truncated file
                raise SchemaError(f"{where}: cannot read Parquet ({e})") from e
            sid = pc.cast(tr["scenario_id"], pa.string())
            tr = tr.filter(pc.is_in(sid, value_set=pa.array(want, pa.string())))
            yield ScenarioSet(tr.to_pandas(), part, dict(self.meta), self.source)

    def load(self) -> ScenarioSet:
        """The whole set in memory (:meth:`ScenarioSet.load`)."""
        return ScenarioSet.load(self.path)

    def with_scenarios(self, scenarios: pd.DataFrame) -> ScenarioFolder:
        """The same folder read with another scenarios table (a split of it, or its rows with
        a split assigned): :meth:`parts` then reads those scenarios' tracks only."""
        out = copy.copy(self)
        out.scenarios = scenarios.reset_index(drop=True)
        return out

    def split(self, name: str) -> ScenarioFolder:
        """The scenarios of split ``name`` (read part by part, as the whole folder)."""
        sc = self.scenarios[self.scenarios["split"] == name]
        if not len(sc):
            raise SchemaError(f"{self.path}: no scenario has split {name!r}")
        return self.with_scenarios(sc)


def _holds(ids: list, bounds: tuple | None) -> bool:
    """Whether one of the sorted ``ids`` lies in ``bounds`` (lowest, highest); True for None."""
    import bisect

    if bounds is None:
        return True
    return bisect.bisect_left(ids, bounds[0]) < bisect.bisect_right(ids, bounds[1])


class ScenarioWriter:
    """Writes a scenario set part by part, in bounded memory: ``with ScenarioWriter(path, meta)
    as w: w.write(part)`` for each :class:`ScenarioSet` part, the tracks appended to one Parquet
    file, the scenarios table and meta written at the end (``finish(scenarios) -> (scenarios,
    meta updates)`` first: a split made from the whole table). Built under a temporary name and
    renamed into place on success (:class:`atomic_dir`): an interrupted write leaves nothing."""

    def __init__(self, path: str | os.PathLike, meta: dict | None = None, finish=None):
        self.path = Path(path)
        self.meta = dict(meta or {})
        self.finish = finish  # scenarios table -> (table, meta updates), before it is written
        self._dir = atomic_dir(self.path)
        self._writer = None
        self._scenarios: list[pd.DataFrame] = []
        self._ids: set = set()

    def __enter__(self) -> ScenarioWriter:
        self._tmp = self._dir.__enter__()
        return self

    def write(self, part: ScenarioSet) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        ids = set(part.scenarios["scenario_id"])
        again = sorted(ids & self._ids)
        if again:
            raise SchemaError(f"{self.path}: scenario {again[0]!r} written twice")
        self._ids |= ids
        table = pa.Table.from_pandas(part.tracks, preserve_index=False)
        if self._writer is None:
            self._writer = pq.ParquetWriter(self._tmp / "tracks.parquet", table.schema)
        elif table.schema != self._writer.schema:
            raise SchemaError(f"{self.path}: a part's tracks columns differ from the first "
                              f"part's ({table.schema.names} against "
                              f"{self._writer.schema.names})")  # fmt: skip
        self._writer.write_table(table)
        self._scenarios.append(part.scenarios)

    def __exit__(self, exc_type, exc, tb):
        try:
            if self._writer is not None:
                self._writer.close()
            if exc_type is None:
                if not self._scenarios:
                    raise SchemaError(f"{self.path}: no part was written")
                sc = pd.concat(self._scenarios, ignore_index=True)
                more = {}
                if self.finish is not None:
                    sc, more = self.finish(sc)
                sc.to_parquet(self._tmp / "scenarios.parquet", index=False)
                meta = {**self.meta, **more, "schema_version": SCHEMA_VERSION}
                (self._tmp / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
        except BaseException as e:
            self._dir.__exit__(type(e), e, e.__traceback__)
            raise
        return self._dir.__exit__(exc_type, exc, tb)


def keep_vehicles_apart(sset: ScenarioSet) -> tuple[ScenarioSet, dict]:
    """The set without the scenarios that share a vehicle with another split.

    A vehicle is one ``agent_id`` of one ``recording``. Each vehicle found in the tracks of
    scenarios of two or more splits stays in one: the split where it is an ego most often,
    else where it appears in most scenarios (ties: train, val, test); every scenario of
    another split that holds it, in any role, is left out. Decided from the memberships before
    anything is left out, so afterwards no vehicle is in two splits. Returns the set and the
    counts: vehicles in two splits before, scenarios and lane changes left out.
    """
    sc, tr = sset.scenarios, sset.tracks
    info = sc.set_index("scenario_id")[["recording", "split"]]
    who = tr[["scenario_id", "agent_id", "is_ego"]].drop_duplicates(["scenario_id", "agent_id"])
    who = who.join(info, on="scenario_id")
    order = {"train": 0, "val": 1, "test": 2}
    n = who.groupby(["recording", "agent_id", "split"]).agg(ego=("is_ego", "sum"),
                                                            seen=("is_ego", "size"))  # fmt: skip
    n = n.reset_index()
    shared = n.groupby(["recording", "agent_id"])["split"].transform("nunique") > 1
    n = n[shared].assign(rank=lambda d: d["split"].map(order))
    n = n.sort_values(["recording", "agent_id", "ego", "seen", "rank"],
                      ascending=[True, True, False, False, True])  # fmt: skip
    home = n.drop_duplicates(["recording", "agent_id"]).set_index(["recording", "agent_id"])
    m = who.join(home["split"].rename("home"), on=["recording", "agent_id"], how="inner")
    gone = set(m.loc[m["split"] != m["home"], "scenario_id"])
    kinds = sc.loc[sc["scenario_id"].isin(gone), "kind"]
    counts = {
        "vehicles_in_two_splits": len(home),
        "scenarios_left_out": len(gone),
        "lane_changes_left_out": int((kinds != "keep").sum()),
    }
    keep_sc = sc[~sc["scenario_id"].isin(gone)].reset_index(drop=True)
    keep_tr = tr[~tr["scenario_id"].isin(gone)].reset_index(drop=True)
    return ScenarioSet._of_valid_tracks(keep_tr, keep_sc, sset.meta, sset.source), counts
