"""The scenario schema: one tidy frames table and one scenario table, stored as Parquet.

A *scenario set* is a folder holding ``frames.parquet``, ``scenarios.parquet`` and ``meta.json``.

Frames: one row per (scenario, role, frame) for all six roles at every frame of the scenario.

=========  ======================================================================================
column     meaning
=========  ======================================================================================
scenario_id  string id of the scenario
frame      integer frame index inside the scenario (10 Hz), strictly increasing with ``t``
t          seconds; 0 at the instant the ego's front centre crosses the lane marking
role       ego, front, following, target_front, target_alongside, target_following
present    False where that neighbour does not exist at that frame (its values are then 0)
x          lateral position of the front centre, m, road frame, grows to the right (lane 1 left)
y          longitudinal position of the front centre, m, grows in the direction of travel
vx, vy     lateral / longitudinal velocity, m/s
ax, ay     lateral / longitudinal acceleration, m/s^2
length     vehicle length, m
width      vehicle width, m
lane_id    lane number (1 = leftmost), -1 where the source does not say
=========  ======================================================================================

Roles are defined per frame relative to the ego's *original* lane (front, following) and its
*target* lane (target_front ahead, target_alongside overlapping longitudinally, target_following
behind), as in the LC_NGSIM data of Dong et al.

Scenarios: ``scenario_id, direction`` (left/right), ``source`` (simulator, ngsim-i80, ...),
``site``, ``split`` (train/val/test or empty) and optional extra columns.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "ROLES",
    "NEIGHBOUR_ROLES",
    "FRAME_COLUMNS",
    "SCENARIO_COLUMNS",
    "VALUE_COLUMNS",
    "SchemaError",
    "ScenarioSet",
    "validate_frames",
    "validate_scenarios",
    "atomic_write_bytes",
    "atomic_dir",
]

ROLES = ("ego", "front", "following", "target_front", "target_alongside", "target_following")
NEIGHBOUR_ROLES = ROLES[1:]
VALUE_COLUMNS = ("x", "y", "vx", "vy", "ax", "ay", "length", "width")
FRAME_COLUMNS = ("scenario_id", "frame", "t", "role", "present", *VALUE_COLUMNS, "lane_id")
SCENARIO_COLUMNS = ("scenario_id", "direction", "source", "site", "split")
DT = 0.1


class SchemaError(ValueError):
    """A file or table does not follow the scenario schema; the message names file and column."""


def _where(source: str | os.PathLike | None) -> str:
    return f"{source}: " if source else ""


def validate_frames(frames: pd.DataFrame, source=None) -> pd.DataFrame:
    """Check a frames table and return it with canonical dtypes, sorted.

    Raises :class:`SchemaError` naming the file (``source``), the column and the first bad row.
    """
    where = _where(source)
    missing = [c for c in FRAME_COLUMNS if c not in frames.columns]
    if missing:
        raise SchemaError(f"{where}missing column(s) {missing}; expected {list(FRAME_COLUMNS)}")
    df = frames.loc[:, list(FRAME_COLUMNS)].copy()
    df["scenario_id"] = df["scenario_id"].astype(str)
    bad_roles = sorted(set(df["role"].astype(str)) - set(ROLES))
    if bad_roles:
        raise SchemaError(f"{where}column 'role' has unknown value(s) {bad_roles}; allowed {ROLES}")
    df["role"] = pd.Categorical(df["role"].astype(str), categories=list(ROLES))
    for col in ("frame", "lane_id"):
        vals = pd.to_numeric(df[col], errors="coerce")
        if vals.isna().any():
            row = int(np.flatnonzero(vals.isna().to_numpy())[0])
            raise SchemaError(f"{where}column '{col}' row {row}: not an integer")
        df[col] = vals.astype(np.int64)
    if df["present"].dtype != bool:
        pres = df["present"]
        ok = pres.isin([True, False, 0, 1])
        if not ok.all():
            row = int(np.flatnonzero(~ok.to_numpy())[0])
            raise SchemaError(f"{where}column 'present' row {row}: not a boolean")
        df["present"] = pres.astype(bool)
    for col in ("t", *VALUE_COLUMNS):
        vals = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(vals)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SchemaError(
                f"{where}column '{col}' row {row}: non-finite value {df[col].iloc[row]!r} "
                "(absent neighbours must hold 0 with present=False, never NaN)"
            )
        df[col] = vals
    key = ["scenario_id", "role", "frame"]
    dup = df.duplicated(key)
    if dup.any():
        row = int(np.flatnonzero(dup.to_numpy())[0])
        r = df.iloc[row]
        raise SchemaError(
            f"{where}duplicate (scenario_id, role, frame) = ({r.scenario_id}, {r.role}, "
            f"{r.frame}) at row {row}"
        )
    df = df.sort_values(["scenario_id", "role", "frame"], kind="stable").reset_index(drop=True)
    # t must increase with frame inside each (scenario, role)
    dt = np.diff(df["t"].to_numpy())
    same = (df["scenario_id"].to_numpy()[1:] == df["scenario_id"].to_numpy()[:-1]) & (
        df["role"].to_numpy()[1:] == df["role"].to_numpy()[:-1]
    )
    bad = same & (dt <= 0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 1
        raise SchemaError(f"{where}column 't' row {row}: frames out of order (t does not increase)")
    # every role at every frame: the tensors are built on a complete grid
    counts = df.groupby(["scenario_id", "role"], observed=False).size().unstack("role")
    if (counts.nunique(axis=1) != 1).any():
        sid = counts.index[(counts.nunique(axis=1) != 1).to_numpy()][0]
        raise SchemaError(
            f"{where}scenario {sid!r}: the six roles do not have the same frames "
            f"(rows per role {counts.loc[sid].to_dict()})"
        )
    ego = df[df["role"] == "ego"]
    if not ego["present"].all():
        row = int(ego.index[~ego["present"].to_numpy()][0])
        raise SchemaError(f"{where}column 'present' row {row}: the ego must be present")
    return df


def validate_scenarios(scen: pd.DataFrame, source=None) -> pd.DataFrame:
    where = _where(source)
    missing = [c for c in SCENARIO_COLUMNS if c not in scen.columns]
    if missing:
        raise SchemaError(f"{where}missing column(s) {missing}; expected {list(SCENARIO_COLUMNS)}")
    df = scen.copy()
    for col in SCENARIO_COLUMNS:
        df[col] = df[col].fillna("").astype(str)
    bad = ~df["direction"].isin(["left", "right", "none"])
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise SchemaError(
            f"{where}column 'direction' row {row}: {df['direction'].iloc[row]!r} is not "
            "'left', 'right' or 'none'"
        )
    dup = df["scenario_id"].duplicated()
    if dup.any():
        row = int(np.flatnonzero(dup.to_numpy())[0])
        raise SchemaError(f"{where}column 'scenario_id' row {row}: duplicate id")
    return df.reset_index(drop=True)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class atomic_dir:
    """Context manager: build a folder under a temporary name, rename it into place on success."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(dir=self.path.parent, prefix=f".{self.path.name}."))
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.path)
        return False


@dataclass
class ScenarioSet:
    """Frames and scenario tables of a data set, validated on construction."""

    frames: pd.DataFrame
    scenarios: pd.DataFrame
    meta: dict = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self):
        self.frames = validate_frames(self.frames, self.source)
        self.scenarios = validate_scenarios(self.scenarios, self.source)
        fs = set(self.frames["scenario_id"].unique())
        ss = set(self.scenarios["scenario_id"])
        if fs != ss:
            extra = sorted(fs ^ ss)[:5]
            raise SchemaError(
                f"{_where(self.source)}frames and scenarios tables disagree on scenario ids "
                f"(e.g. {extra})"
            )

    def __len__(self) -> int:
        return len(self.scenarios)

    @property
    def has_neighbours(self) -> bool:
        nb = self.frames[self.frames["role"] != "ego"]
        return bool(nb["present"].any())

    def subset(self, scenario_ids) -> ScenarioSet:
        ids = [str(s) for s in scenario_ids]
        idset = set(ids)
        fr = self.frames[self.frames["scenario_id"].isin(idset)]
        sc = self.scenarios.set_index("scenario_id").loc[ids].reset_index()
        return ScenarioSet(fr, sc, dict(self.meta), self.source)

    def split(self, name: str) -> ScenarioSet:
        ids = self.scenarios.loc[self.scenarios["split"] == name, "scenario_id"]
        if len(ids) == 0:
            raise SchemaError(f"{_where(self.source)}no scenario has split {name!r}")
        return self.subset(ids)

    def with_split(self, fractions=(0.7, 0.15, 0.15), seed: int = 0) -> ScenarioSet:
        """Assign train/val/test by scenario (never by frame), deterministic for ``seed``."""
        if len(fractions) != 3 or abs(sum(fractions) - 1) > 1e-6 or min(fractions) < 0:
            raise ValueError(
                f"fractions must be three non-negative numbers summing to 1: {fractions}"
            )
        ids = np.array(sorted(self.scenarios["scenario_id"]))
        rng = np.random.default_rng(seed)
        rng.shuffle(ids)
        n = len(ids)
        n_tr = int(round(fractions[0] * n))
        n_va = int(round(fractions[1] * n))
        lab = {s: "train" for s in ids[:n_tr]}
        lab.update({s: "val" for s in ids[n_tr : n_tr + n_va]})
        lab.update({s: "test" for s in ids[n_tr + n_va :]})
        sc = self.scenarios.copy()
        sc["split"] = sc["scenario_id"].map(lab)
        meta = dict(self.meta, split_seed=seed, split_fractions=list(fractions))
        return ScenarioSet(self.frames, sc, meta, self.source)

    def ego_only(self) -> ScenarioSet:
        """The same scenarios with every neighbour marked absent (an ego-only data set)."""
        f = self.frames.copy()
        nb = (f["role"] != "ego").to_numpy()
        f.loc[nb, "present"] = False
        f.loc[nb, list(VALUE_COLUMNS)] = 0.0
        f.loc[nb, "lane_id"] = -1
        return ScenarioSet(f, self.scenarios, dict(self.meta, ego_only=True), self.source)

    def role_array(self, scenario_id: str, role: str, column: str) -> np.ndarray:
        f = self.frames
        m = (f["scenario_id"] == str(scenario_id)) & (f["role"] == role)
        return f.loc[m, column].to_numpy()

    def save(self, path: str | os.PathLike) -> Path:
        """Write the set as a folder, atomically (built under a temporary name, then renamed)."""
        path = Path(path)
        with atomic_dir(path) as tmp:
            self.frames.to_parquet(tmp / "frames.parquet", index=False)
            self.scenarios.to_parquet(tmp / "scenarios.parquet", index=False)
            (tmp / "meta.json").write_text(json.dumps(self.meta, indent=2, default=str))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ScenarioSet:
        path = Path(path)
        if not path.is_dir():
            raise SchemaError(
                f"{path}: not a scenario-set folder (frames.parquet, scenarios.parquet)"
            )
        for name in ("frames.parquet", "scenarios.parquet"):
            if not (path / name).exists():
                raise SchemaError(f"{path / name}: missing")
        try:
            frames = pd.read_parquet(path / "frames.parquet")
            scen = pd.read_parquet(path / "scenarios.parquet")
        except Exception as e:  # pyarrow raises many types for a truncated file
            raise SchemaError(f"{path}: cannot read Parquet ({e})") from e
        meta = {}
        if (path / "meta.json").exists():
            meta = json.loads((path / "meta.json").read_text())
        validate_frames(frames, path / "frames.parquet")
        validate_scenarios(scen, path / "scenarios.parquet")
        return cls(frames, scen, meta, str(path))

    @classmethod
    def concat(cls, sets: list[ScenarioSet]) -> ScenarioSet:
        return cls(
            pd.concat([s.frames for s in sets], ignore_index=True),
            pd.concat([s.scenarios for s in sets], ignore_index=True),
            {"parts": [s.meta for s in sets]},
        )


def empty_role_rows(scenario_id: str, frames: np.ndarray, t: np.ndarray, role: str) -> pd.DataFrame:
    """Rows of an absent role (present=False, zeros) on the given frames."""
    n = len(frames)
    d = {
        "scenario_id": [scenario_id] * n,
        "frame": frames.astype(np.int64),
        "t": t.astype(np.float64),
        "role": [role] * n,
        "present": np.zeros(n, bool),
    }
    for c in VALUE_COLUMNS:
        d[c] = np.zeros(n)
    d["lane_id"] = np.full(n, -1, np.int64)
    return pd.DataFrame(d)
