"""The scenario schema (version 2): agent tracks, one table per set, stored as Parquet.

A *scenario set* is a folder holding ``tracks.parquet``, ``scenarios.parquet`` and ``meta.json``
(with ``"schema_version": 2``).

Tracks: one row per (scenario, agent, frame) where that agent was observed. A scenario holds the
ego and every vehicle seen on the ego's lane and both adjacent lanes. Roles ("front",
"left_alongside", ...) are *not* stored: the task builder computes them from what is known at the
forecast time t0 (:mod:`arnp_pyro.data.tasks`).

==========  =====================================================================================
column      meaning
==========  =====================================================================================
scenario_id string id of the scenario
agent_id    integer id of the vehicle inside its scenario
is_ego      True for the one ego vehicle of the scenario (present at every frame)
frame       integer frame index (10 Hz); the same frame means the same instant for every agent
t           seconds; 0 when the ego's front centre crosses the lane marking (for a lane keep: a
            reference instant drawn like a crossing time)
x           lateral position of the front centre, m, road frame, grows to the right (lane 1 left)
y           longitudinal position of the front centre, m, grows in the direction of travel
vx, vy      lateral / longitudinal velocity, m/s (from observations up to that frame)
ax, ay      lateral / longitudinal acceleration, m/s^2
length      vehicle length, m
width       vehicle width, m
lane_id     lane number (1 = leftmost), -1 where the source does not say
fixed_role  optional: the role a data set fixed for this vehicle (LC_NGSIM ``.mat`` files choose
            their five neighbours themselves); empty string elsewhere
==========  =====================================================================================

Scenarios: ``scenario_id``, ``kind`` (``left``, ``right``, ``keep``), ``source``, ``site``,
``split`` (train/val/test or empty), ``origin_lane`` and ``target_lane`` (the ego's lane before
and after the change, equal for a keep, -1 where unknown), the lane geometry as straight lanes in
road coordinates: ``lane_x0`` (lateral position of lane 1's left marking, m), ``lane_width`` (m)
and ``n_lanes`` (0 where the source has no geometry), and optional extra columns.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

__all__ = [
    "SCHEMA_VERSION",
    "TRACK_COLUMNS",
    "SCENARIO_COLUMNS",
    "VALUE_COLUMNS",
    "KINDS",
    "DT",
    "LANE_WIDTH",
    "SchemaError",
    "validate_tracks",
    "validate_scenarios",
    "scenario_row",
    "block_bounds",
    "causal_diff",
]

SCHEMA_VERSION = 2


VALUE_COLUMNS = ("x", "y", "vx", "vy", "ax", "ay", "length", "width")


TRACK_COLUMNS = ("scenario_id", "agent_id", "is_ego", "frame", "t", *VALUE_COLUMNS, "lane_id")


SCENARIO_COLUMNS = (
    "scenario_id",
    "kind",
    "source",
    "site",
    "split",
    "origin_lane",
    "target_lane",
    "lane_x0",
    "lane_width",
    "n_lanes",
)


KINDS = ("left", "right", "keep")


DT = 0.1


#: m, the NGSIM sites' lane width (12 ft): the simulator's, and the fallback where a file
#: gives no lane geometry
LANE_WIDTH = 3.66


REGENERATE = (
    "regenerate it: `arnp simulate --out DIR` for simulated data, or re-import the raw files "
    "(`arnp ngsim extract`, `arnp ngsim import-mat`, `arnp ngsim import-kinematics`)"
)


class SchemaError(ValueError):
    """A file or table does not follow the scenario schema; the message names file and column."""


def where_prefix(source: str | os.PathLike | None) -> str:
    return f"{source}: " if source else ""


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _integers(df: pd.DataFrame, col: str, where: str) -> None:
    vals = pd.to_numeric(df[col], errors="coerce")
    bad = vals.isna().to_numpy() | ~np.isfinite(vals.to_numpy(dtype=float, na_value=np.nan))
    if bad.any():
        row = _first(bad)
        raise SchemaError(
            f"{where}column '{col}' row {row}: not an integer ({df[col].iloc[row]!r})"
        )
    if (vals != np.round(vals)).any():
        row = _first((vals != np.round(vals)).to_numpy())
        raise SchemaError(f"{where}column '{col}' row {row}: not an integer ({vals.iloc[row]!r})")
    df[col] = vals.astype(np.int64)


def _booleans(df: pd.DataFrame, col: str, where: str) -> None:
    if df[col].dtype == bool:
        return
    ok = df[col].isin([True, False, 0, 1])
    if not ok.all():
        row = _first(~ok.to_numpy())
        raise SchemaError(f"{where}column '{col}' row {row}: not a boolean ({df[col].iloc[row]!r})")
    df[col] = df[col].astype(bool)


def _finite(df: pd.DataFrame, col: str, where: str) -> None:
    vals = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(vals)
    if bad.any():
        row = _first(bad)
        raise SchemaError(
            f"{where}column '{col}' row {row}: non-finite or non-numeric value "
            f"{df[col].iloc[row]!r} (an agent that is not observed has no row, never NaN)"
        )
    df[col] = vals


def _key_order_codes(df: pd.DataFrame) -> np.ndarray | None:
    """Each row's scenario code [n] (0, 1, ... in order of appearance) where the rows are in
    strictly increasing (scenario_id, agent_id, frame) order, else None."""
    codes, uniques = pd.factorize(df["scenario_id"], sort=False)
    if np.any(np.diff(codes) < 0) or not pd.Index(uniques).is_monotonic_increasing:
        return None
    aid, fr = df["agent_id"].to_numpy(), df["frame"].to_numpy()
    da = aid[1:] - aid[:-1]
    later = (codes[1:] != codes[:-1]) | (da > 0) | ((da == 0) & (fr[1:] > fr[:-1]))
    return codes if later.all() else None


def validate_tracks(tracks: pd.DataFrame, source=None) -> pd.DataFrame:
    """Check a tracks table and return it with canonical dtypes, sorted by scenario, agent, frame.

    Raises :class:`SchemaError` naming the file (``source``), the column and the first bad row.
    """
    where = where_prefix(source)
    if "role" in tracks.columns and "agent_id" not in tracks.columns:
        raise SchemaError(
            f"{where}a version-1 frames table (roles stored per frame, which leaked the future); "
            + REGENERATE
        )
    missing = [c for c in TRACK_COLUMNS if c not in tracks.columns]
    if missing:
        raise SchemaError(f"{where}missing column(s) {missing}; expected {list(TRACK_COLUMNS)}")
    cols = list(TRACK_COLUMNS) + (["fixed_role"] if "fixed_role" in tracks.columns else [])
    df = tracks.loc[:, cols].copy()
    if len(df) == 0:
        raise SchemaError(f"{where}the tracks table is empty")
    df["scenario_id"] = df["scenario_id"].astype(str)
    for col in ("agent_id", "frame", "lane_id"):
        _integers(df, col, where)
    _booleans(df, "is_ego", where)
    for col in ("t", *VALUE_COLUMNS):
        _finite(df, col, where)
    if "fixed_role" in df.columns:
        df["fixed_role"] = df["fixed_role"].fillna("").astype(str)
    codes = _key_order_codes(df)  # [n] scenario, in key order
    if codes is not None:  # then no duplicate, nothing to sort (a simulated set, a saved one)
        df = df.reset_index(drop=True)
    else:
        dup = df.duplicated(["scenario_id", "agent_id", "frame"])
        if dup.any():
            row = _first(dup.to_numpy())
            r = df.iloc[row]
            raise SchemaError(
                f"{where}duplicate (scenario_id, agent_id, frame) = ({r.scenario_id}, "
                f"{r.agent_id}, {r.frame}) at row {row}"
            )
        df = df.sort_values(["scenario_id", "agent_id", "frame"], kind="stable")
        df = df.reset_index(drop=True)
        codes = pd.factorize(df["scenario_id"], sort=False)[0]
    aid = df["agent_id"].to_numpy()
    same = (codes[1:] == codes[:-1]) & (aid[1:] == aid[:-1])
    bad = same & (np.diff(df["t"].to_numpy()) <= 0)
    if bad.any():
        row = _first(bad) + 1
        raise SchemaError(f"{where}column 't' row {row}: frames out of order (t does not increase)")
    _check_egos_and_frames(df, codes, where)
    return df


def _check_egos_and_frames(df: pd.DataFrame, codes: np.ndarray, where: str) -> None:
    """One ego per scenario, the same agent at every row, observed at consecutive frames; a
    frame one instant for every agent of its scenario. On rows in key order (so each
    scenario's and each agent's rows are contiguous), ``codes`` [n] the rows' scenarios in
    order of appearance (so in key order too): numpy over the rows' groups, the first bad one
    named (its id read only then: an id column of strings is slow to convert whole)."""
    sid = df["scenario_id"]
    aid, frame, t = (df[c].to_numpy() for c in ("agent_id", "frame", "t"))
    is_ego = df["is_ego"].to_numpy()
    starts = np.flatnonzero(np.r_[True, (codes[1:] != codes[:-1]) | (aid[1:] != aid[:-1])])
    ends = np.r_[starts[1:], len(df)]  # [G] each (scenario, agent)'s rows: starts..ends
    some = np.logical_or.reduceat(is_ego, starts)  # [G]
    every = np.logical_and.reduceat(is_ego, starts)
    egos = np.bincount(codes[starts], weights=some, minlength=codes[-1] + 1)  # [S]
    first_row = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])  # [S]
    if (egos == 0).any():
        s = sid.iloc[first_row[_first(egos == 0)]]
        raise SchemaError(f"{where}column 'is_ego': scenario {s!r} has no ego")
    if (egos > 1).any():
        s = sid.iloc[first_row[_first(egos > 1)]]
        raise SchemaError(f"{where}column 'is_ego': scenario {s!r} has more than one ego agent")
    if (some & ~every).any():
        r = starts[_first(some & ~every)]
        raise SchemaError(
            f"{where}column 'is_ego': agent {aid[r]} of scenario {sid.iloc[r]!r} is the ego on "
            "some rows only"
        )
    e0, e1 = starts[every], ends[every]  # [S] the ego's rows, its frames increasing
    gaps = frame[e1 - 1] - frame[e0] + 1 - (e1 - e0)
    if (gaps != 0).any():
        s = sid.iloc[e0[_first(gaps != 0)]]
        raise SchemaError(
            f"{where}column 'frame': the ego of scenario {s!r} is missing at some frames "
            "(the ego must be observed at every frame of its scenario)"
        )
    # a frame is one instant for every agent of a scenario: rows of one (scenario, frame)
    # together, in key order, then each one's spread of t
    key = codes.astype(np.int64) * int(frame.max() - frame.min() + 1) + (frame - frame.min())
    order = np.argsort(key, kind="stable")
    k = key[order]
    at = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    spread = np.maximum.reduceat(t[order], at) - np.minimum.reduceat(t[order], at)
    if (spread > 1e-6).any():
        r = order[at[_first(spread > 1e-6)]]
        raise SchemaError(
            f"{where}column 't': frame {frame[r]} of scenario {sid.iloc[r]!r} has several times"
        )


def from_zero(index) -> bool:
    """Whether ``index`` is the RangeIndex 0, 1, ... that a validated table has."""
    return isinstance(index, pd.RangeIndex) and index.start == 0 and index.step == 1


def validate_scenarios(scen: pd.DataFrame, source=None) -> pd.DataFrame:
    where = where_prefix(source)
    if "direction" in scen.columns and "kind" not in scen.columns:
        raise SchemaError(
            f"{where}a version-1 scenarios table ('direction', no 'kind'); " + REGENERATE
        )
    missing = [c for c in SCENARIO_COLUMNS if c not in scen.columns]
    if missing:
        raise SchemaError(f"{where}missing column(s) {missing}; expected {list(SCENARIO_COLUMNS)}")
    df = scen.copy().reset_index(drop=True)
    for col in ("scenario_id", "kind", "source", "site", "split"):
        df[col] = df[col].fillna("").astype(str)
    for col in ("origin_lane", "target_lane", "n_lanes"):
        _integers(df, col, where)
    for col in ("lane_x0", "lane_width"):
        _finite(df, col, where)
    bad = ~df["kind"].isin(KINDS)
    if bad.any():
        row = _first(bad.to_numpy())
        raise SchemaError(
            f"{where}column 'kind' row {row}: {df['kind'].iloc[row]!r} is not one of {list(KINDS)}"
        )
    bad = (df["n_lanes"] > 0) & (df["lane_width"] <= 0)
    if bad.any():
        row = _first(bad.to_numpy())
        raise SchemaError(f"{where}column 'lane_width' row {row}: must be > 0 where n_lanes > 0")
    known = (df["origin_lane"] >= 0) & (df["target_lane"] >= 0)
    keep = df["kind"] == "keep"
    bad = known & (keep != (df["origin_lane"] == df["target_lane"]))
    bad |= known & ~keep & ((df["target_lane"] - df["origin_lane"]).abs() != 1)
    bad |= known & (df["kind"] == "left") & (df["target_lane"] > df["origin_lane"])
    bad |= known & (df["kind"] == "right") & (df["target_lane"] < df["origin_lane"])
    if bad.any():
        row = _first(bad.to_numpy())
        r = df.iloc[row]
        raise SchemaError(
            f"{where}row {row}: kind {r.kind!r} does not fit origin_lane {r.origin_lane} -> "
            f"target_lane {r.target_lane} (lane 1 is the leftmost)"
        )
    dup = df["scenario_id"].duplicated()
    if dup.any():
        row = _first(dup.to_numpy())
        raise SchemaError(f"{where}column 'scenario_id' row {row}: duplicate id")
    return df


def scenario_row(scenario_id: str, kind: str, source: str, site: str, **extra) -> dict:
    """A scenarios-table row with the geometry unknown unless given."""
    row = {
        "scenario_id": scenario_id,
        "kind": kind,
        "source": source,
        "site": site,
        "split": "",
        "origin_lane": -1,
        "target_lane": -1,
        "lane_x0": 0.0,
        "lane_width": 0.0,
        "n_lanes": 0,
    }
    row.update(extra)
    return row


def causal_diff(v: np.ndarray, dt: float = DT, axis: int = 0) -> np.ndarray:
    """Backward difference along ``axis`` (the first value repeats the second): a frame's rate
    of change uses that frame and the one before, never a later one."""
    v = np.asarray(v, dtype=np.float64)
    d = np.diff(v, axis=axis) / dt
    first = (
        np.take(d, [0], axis=axis)
        if v.shape[axis] > 1
        else np.zeros_like(np.take(v, [0], axis=axis))
    )
    return np.concatenate([first, d], axis=axis)


def block_bounds(frame: int, size: int, gap: int, first: int, last: int) -> tuple[int, int, int]:
    """``(block, start, stop)`` of the split block of ``size`` frames holding ``frame``, on a
    recording whose frames run ``first``..``last``: the frames a scenario of that block may
    use, ``start`` <= f < ``stop``, less ``gap // 2`` at each edge that borders another block
    (none at the recording's own ends)."""
    b, half = int(frame) // size, gap // 2
    start = b * size + half if b * size > first else first
    stop = (b + 1) * size - half if (b + 1) * size <= last else last + 1
    return b, start, stop
