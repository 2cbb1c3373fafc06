"""Reader for ego-kinematics CSV files (the format of the shared real I-80 lane changes).

Columns: ``veh_id`` (sequence number; the rows of one sequence are consecutive), ``target_vel_x``
(lateral velocity, m/s, negative towards the left), ``target_vel_y`` (longitudinal velocity, m/s),
``target_acc_x``, ``target_acc_y`` (m/s^2), optionally ``ref_heading`` and ``yaw_rate``.
10 Hz; there are no positions, so they are integrated from the velocities (trapezoid rule,
starting at 0).

The result is an ego-only scenario set (the tracks hold the ego alone). For a lane change the
crossing instant (t = 0) is taken where the integrated lateral position has covered half of its
total shift; for lane keeping (``kind='keep'``) at the middle of the sequence. There is no lane
geometry (``n_lanes = 0``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.scenario_set import ScenarioSet
from arnp_pyro.data.schema import DT, SchemaError, scenario_row

__all__ = [
    "KINEMATICS_COLUMNS",
    "read_kinematics_csv",
    "read_kinematics_folder",
    "real_i80_samples",
    "real_i80_stats",
    "through_kinematics_reader",
]

KINEMATICS_COLUMNS = ("veh_id", "target_vel_x", "target_vel_y", "target_acc_x", "target_acc_y")


def _load(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except Exception as e:
        raise SchemaError(f"{path}: cannot read as CSV ({e})") from e
    missing = [c for c in KINEMATICS_COLUMNS if c not in df.columns]
    if missing:
        raise SchemaError(
            f"{path}: missing column(s) {missing}; an ego-kinematics CSV has "
            f"{list(KINEMATICS_COLUMNS)}"
        )
    for c in KINEMATICS_COLUMNS:
        vals = pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(vals)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SchemaError(f"{path}: column '{c}' row {row + 2}: not a finite number")
        df[c] = vals
    vid = df["veh_id"].to_numpy()
    starts = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1]])
    if len(np.unique(vid)) != len(starts):
        raise SchemaError(f"{path}: column 'veh_id': the rows of a sequence are not consecutive")
    speed = np.abs(df["target_vel_y"].to_numpy())
    if np.median(speed) > 60:
        raise SchemaError(
            f"{path}: column 'target_vel_y' has median {np.median(speed):.1f}: not m/s (ft/s?)"
        )
    return df


def _kind_from_name(path: Path) -> str | None:
    name = path.name.lower()
    if name.startswith("left"):
        return "left"
    if name.startswith("right"):
        return "right"
    if name.startswith("lk"):
        return "keep"
    return None


def _sequence(g: pd.DataFrame, kind: str | None, sid: str, agent_id: int):
    """One sequence's ego track (positions integrated from the velocities, t = 0 at the
    half-shift instant or, for a keep, the middle) and its kind; None under 10 frames."""
    vx = g["target_vel_x"].to_numpy()
    vy = g["target_vel_y"].to_numpy()
    n = len(g)
    if n < 10:
        return None
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * DT)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * DT)])
    d = kind
    shift = x[-1] - x[0]
    if d is None:
        d = "keep" if abs(shift) < 0.5 else ("left" if shift < 0 else "right")
    if d == "keep" or abs(shift) < 0.5:
        k0 = n // 2
    else:
        frac = (x - x[0]) / shift
        k0 = int(np.flatnonzero(frac >= 0.5)[0])
    fr = np.arange(n)
    ego = pd.DataFrame(
        {
            "scenario_id": sid,
            "agent_id": agent_id,
            "is_ego": True,
            "frame": fr,
            "t": np.round((fr - k0) * DT, 6),
            "x": x,
            "y": y,
            "vx": vx,
            "vy": vy,
            "ax": g["target_acc_x"].to_numpy(),
            "ay": g["target_acc_y"].to_numpy(),
            "length": 4.6,
            "width": 1.85,
            "lane_id": -1,
        }
    )
    return ego, d


def read_kinematics_csv(
    path: str | os.PathLike,
    kind: str | None = None,
    site: str = "ngsim-i80",
    source: str = "ngsim-i80-kinematics",
) -> ScenarioSet:
    """Read one ego-kinematics CSV as an ego-only :class:`ScenarioSet`.

    ``kind`` (left/right/keep) defaults to the file name's prefix (``leftlc``, ``rightlc``,
    ``lk``), else to the sign of the lateral shift.
    """
    path = Path(path)
    df = _load(path)
    if kind is not None and kind not in ("left", "right", "keep"):
        raise ValueError(f"kind must be 'left', 'right' or 'keep', got {kind!r}")
    kind = kind or _kind_from_name(path)
    frames, rows = [], []
    for vid, g in df.groupby("veh_id", sort=False):
        seq = _sequence(g, kind, f"{path.stem}-{int(vid)}", int(vid))
        if seq is None:
            continue
        frames.append(seq[0])
        sid = seq[0]["scenario_id"].iat[0]
        rows.append(scenario_row(sid, seq[1], source, site, file=path.name))
    if not rows:
        raise SchemaError(f"{path}: no sequence of 10 frames or more")
    meta = {
        "reader": "kinematics",
        "file": str(path),
        "note": "ego-only; positions integrated from velocities; vehicle size assumed",
    }
    return ScenarioSet(pd.concat(frames, ignore_index=True), pd.DataFrame(rows), meta, str(path))


def read_kinematics_folder(path: str | os.PathLike, lane_changes_only: bool = False) -> ScenarioSet:
    """All ego-kinematics CSVs of a folder (lane keeping ``lk_*`` too, unless
    ``lane_changes_only``)."""
    path = Path(path)
    files = sorted(path.glob("*.csv"))
    if lane_changes_only:
        files = [f for f in files if _kind_from_name(f) in ("left", "right")]
    if not files:
        raise SchemaError(f"{path}: no ego-kinematics CSV files found")
    sets = [read_kinematics_csv(f) for f in files]
    out = ScenarioSet.concat(sets)
    out.source = str(path)
    out.meta = {"reader": "kinematics", "folder": str(path), "files": [f.name for f in files]}
    return out


def real_i80_samples(folder: str | os.PathLike) -> tuple[list[np.ndarray], np.ndarray]:
    """(lateral-velocity sequences, speeds) of the real lane-change CSVs of ``folder``."""
    folder = Path(folder)
    seqs, speeds = [], []
    for name in ("leftlc_i80.csv", "rightlc_i80.csv"):
        df = _load(folder / name)
        for _, g in df.groupby("veh_id", sort=False):
            seqs.append(g["target_vel_x"].to_numpy())
        speeds.append(df["target_vel_y"].to_numpy())
    return seqs, np.concatenate(speeds)


def real_i80_stats(folder: str | os.PathLike) -> dict:
    """Statistics of :mod:`arnp_pyro.data.stats` on the real lane-change CSVs of ``folder``."""
    from ..stats import summarise

    return summarise(*real_i80_samples(folder))


# the kinematics file's columns from a track's
_AS_COLUMNS = {
    "target_vel_x": "vx",
    "target_vel_y": "vy",
    "target_acc_x": "ax",
    "target_acc_y": "ay",
}


def _extents(sset: ScenarioSet) -> dict[bool, np.ndarray]:
    """``{is a keep: [n, 2] (first t, last t) of each ego sequence}``."""
    kinds = sset.scenarios.set_index("scenario_id")["kind"]
    ext = sset.ego.groupby("scenario_id")["t"].agg(["min", "max"])
    keep = (kinds.reindex(ext.index) == "keep").to_numpy()
    return {True: ext.to_numpy()[keep], False: ext.to_numpy()[~keep]}


def through_kinematics_reader(
    sset: ScenarioSet, like: ScenarioSet | None = None, seed: int = 0
) -> ScenarioSet:
    """``sset``'s ego motion as the kinematics reader sees a real sequence: its velocities and
    accelerations alone, the positions integrated from them, t = 0 moved to where half of the
    sequence's lateral shift is covered (the middle, for a keep).

    With ``like`` (a set read by this module, e.g. the real I-80 files), each sequence is first
    cut to the extent, relative to its own t = 0, of a sequence of ``like`` of the same class
    (lane change or keep), drawn with ``seed``; a cut that leaves under 10 frames keeps the
    whole sequence. So simulated and real sequences compare like with like: the real files
    define t = 0 by the half-shift rule and stop a few seconds after it, where a simulated
    sequence's t = 0 is the instant the ego crosses the marking.
    """
    rng = np.random.default_rng(seed)
    pool = _extents(like) if like is not None else None
    kinds = sset.scenarios.set_index("scenario_id")["kind"]
    frames, rows = [], []
    for sid, g in sset.ego.groupby("scenario_id", sort=False):
        kind = kinds[sid]
        ext = pool[kind == "keep"] if pool is not None else ()
        if len(ext):
            lo, hi = ext[rng.integers(len(ext))]
            t = g["t"].to_numpy()
            cut = g[(t >= lo - 1e-6) & (t <= hi + 1e-6)]
            g = cut if len(cut) >= 10 else g
        seq = _sequence(
            pd.DataFrame({k: g[v].to_numpy() for k, v in _AS_COLUMNS.items()}),
            kind,
            sid,
            int(g["agent_id"].iat[0]),
        )
        if seq is None:
            continue
        frames.append(seq[0])
        rows.append(scenario_row(sid, kind, "through-kinematics-reader", "", file=""))
    if not rows:
        raise SchemaError("through_kinematics_reader: no ego sequence of 10 frames or more")
    sc = pd.DataFrame(rows).set_index("scenario_id")
    old = sset.scenarios.set_index("scenario_id")
    for c in ("site", "split"):
        sc[c] = old.loc[sc.index, c].to_numpy()
    meta = {"reader": "kinematics", "through": sset.meta, "like": like is not None, "seed": seed}
    return ScenarioSet(pd.concat(frames, ignore_index=True), sc.reset_index(), meta)
