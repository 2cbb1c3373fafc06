"""Reader of highD recordings, the drone recordings of German highways by ika, RWTH Aachen
(Krajewski et al., ITSC 2018), read from a local copy (not exiD's: its tracks and lanes are
another layout, docs/data.md).
Nothing of them is in this repository (their licence forbids it): point the reader at yours.

A recording ``NN`` is three CSV files, in a folder (or its ``data/`` subfolder):

* ``NN_recordingMeta.csv``: ``id, frameRate, upperLaneMarkings, lowerLaneMarkings`` (the lane
  markings' image ``y``, metres, ``;``-separated, the upper carriageway first), ...;
* ``NN_tracksMeta.csv``: ``id, drivingDirection`` (1: the upper carriageway, driving towards
  smaller ``x``; 2: the lower one, towards larger ``x``), ``class``, ...;
* ``NN_tracks.csv``: ``frame, id, x, y, width, height, xVelocity, yVelocity, xAcceleration,
  yAcceleration, laneId``, ... one row per vehicle and frame, ``(x, y)`` the top left corner of
  the bounding box in image coordinates (``y`` down), ``width`` the length along ``x`` and
  ``height`` the vehicle's width.

What the reader does:

1. **Each carriageway its own road**, in the schema's frame: ``x`` the distance from the
   carriageway's leftmost marking as its drivers see it, growing to their right; ``y`` along
   the direction of travel (the front centre: ``x + width`` on the lower carriageway, ``x`` on
   the upper one). Velocities and accelerations are the recording's, turned into that frame.
2. **Lanes from the recording's lane ids**: highD numbers the strips between markings from the
   top of the image (the upper carriageway's lanes 2, 3, 4 for three lanes, the lower's 6, 7,
   8); a carriageway's lanes are renumbered from its drivers' left (1 = the lane beside the
   median). Ids outside the carriageway are off the lanes (-1). The report counts the frames
   where the id disagrees with the lane of the front centre between the markings.
3. **10 Hz, causally**: each 10 Hz frame takes the latest recorded frame at or before it, its
   position moved on at its recorded velocity for the time since (at 25 Hz at most 0.04 s);
   no frame depends on a later one.
4. **Every vehicle an ego in turn** (:func:`~arnp_pyro.data.readers.pieces.track_pieces`, as the
   CommonRoad reader does): pieces with one change held ``min_stay_s`` on both sides are
   ``left`` / ``right`` scenarios (``t = 0`` the first frame on the new lane), pieces without
   one ``keep``; each scenario holds every vehicle within ``max_range`` on the ego's lanes and
   those beside them.
5. **Split by recording** (vehicles of one recording share traffic), stratified by changes.

One recording is read at a time, its tracks file in chunks of whole vehicles (the needed
columns only) turned into 10 Hz road tables, so memory is that of a recording's road tables;
:func:`import_highd` writes the scenarios to a folder part by part, so that they need not fit
in memory either (``make bench``: a 1 GB recording). Errors name the file and the column: a
missing column, a non-number, frames out of order within a vehicle, a vehicle moving against
its driving direction (reported and dropped), markings that do not cover a carriageway's
lanes.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.scenario_set import ScenarioSet, ScenarioWriter, split_labels
from arnp_pyro.data.schema import DT, SchemaError, scenario_row

from .csv_checks import check_header, check_order, numeric_columns
from .ngsim import event_tracks, rows_by_frame
from .pieces import track_pieces

__all__ = ["HighDReport", "read_highd", "import_highd", "highd_recordings", "is_highd_folder",
           "TRACK_COLUMNS"]  # fmt: skip

TRACK_COLUMNS = ("frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity",
                 "xAcceleration", "yAcceleration", "laneId")  # fmt: skip
META_COLUMNS = ("id", "drivingDirection")
RECORDING_COLUMNS = ("id", "frameRate", "upperLaneMarkings", "lowerLaneMarkings")
_NAME = re.compile(r"^(\d+)_tracks\.csv$")


@dataclass
class HighDReport:
    """What a read kept and dropped, and why (summed over recordings)."""

    recordings: int = 0
    vehicles: int = 0
    vehicles_against_direction: int = 0  # moving against their drivingDirection: dropped
    vehicles_off_lanes: int = 0
    pieces_too_short: int = 0
    lane_changes_found: int = 0
    lane_changes_kept: int = 0
    lane_changes_left: int = 0
    lane_changes_right: int = 0
    skipped_unstable: int = 0
    skipped_not_adjacent: int = 0
    keeps: int = 0
    lane_id_disagreements: int = 0  # 10 Hz frames whose lane id is not the marking lane

    def as_dict(self) -> dict:
        return asdict(self)


def highd_recordings(path) -> list[tuple[str, Path]]:
    """(recording id, folder) of each ``NN_tracks.csv`` in ``path`` (a folder, its ``data/``
    subfolder, or one tracks file), in id order."""
    p = Path(path)
    if p.is_file():
        m = _NAME.match(p.name)
        if not m:
            raise SchemaError(f"{p}: not a highD tracks file (NN_tracks.csv)")
        return [(m.group(1), p.parent)]
    for folder in (p, p / "data"):
        found = sorted((m.group(1), folder) for f in folder.glob("*_tracks.csv")
                       if (m := _NAME.match(f.name)))  # fmt: skip
        if found:
            return found
    raise SchemaError(f"{p}: no highD recording (NN_tracks.csv) in it or in its data/ folder")


def is_highd_folder(path) -> bool:
    """Whether ``path`` holds highD recordings (tracks, tracks meta and recording meta)."""
    try:
        rid, folder = highd_recordings(path)[0]
    except SchemaError:
        return False
    return (folder / f"{rid}_tracksMeta.csv").exists()


def _csv(path: Path, columns, dtype=None) -> pd.DataFrame:
    """The ``columns`` of a (small) CSV file, checked: present and, for ``dtype`` float,
    numbers."""
    check_header(path, columns, "each highD recording")
    df = pd.read_csv(path, usecols=list(columns))
    return df if dtype is None else numeric_columns(df, path, columns, dtype)


#: rows of a tracks file read at a time (memory: about 100 bytes a row, whatever the file)
CHUNK_ROWS = 500_000


def _vehicle_chunks(path: Path, chunk_rows: int = CHUNK_ROWS):
    """A tracks file's needed columns, checked, in chunks of whole vehicles (a vehicle's rows
    are together in highD's files; the last vehicle of a chunk waits for the next one)."""
    check_header(path, TRACK_COLUMNS, "each highD recording")
    carry, first = None, 0
    for chunk in pd.read_csv(path, usecols=list(TRACK_COLUMNS), chunksize=chunk_rows):
        chunk = numeric_columns(chunk.reset_index(drop=True), path, TRACK_COLUMNS, np.float64,
                                first)  # fmt: skip
        start = first - (len(carry) if carry is not None else 0)
        first += len(chunk)
        tr = chunk if carry is None else pd.concat([carry, chunk], ignore_index=True)
        check_order(tr, path, "id", "frame", "vehicle", start)
        ids = tr["id"].to_numpy()
        last = np.flatnonzero(ids == ids[-1])[0]
        carry = tr.iloc[last:]
        if last:
            yield tr.iloc[:last]
    if carry is not None and len(carry):
        yield carry


def _markings(rec: pd.DataFrame, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The upper and lower carriageways' markings (image y, increasing)."""
    out = []
    for c in ("upperLaneMarkings", "lowerLaneMarkings"):
        try:
            m = np.sort(np.asarray([float(v) for v in str(rec[c].iloc[0]).split(";")]))
        except ValueError:
            raise SchemaError(f"{path}: column {c!r}: {rec[c].iloc[0]!r} is not ';'-separated "
                              "numbers") from None  # fmt: skip
        if len(m) < 2:
            raise SchemaError(f"{path}: column {c!r}: a carriageway needs two markings or more")
        out.append(m)
    return out[0], out[1]


def _resampled(t: np.ndarray, cols: dict) -> tuple[np.ndarray, dict]:
    """One vehicle's rows at 10 Hz, causally: the latest recorded row at or before each frame,
    positions moved on at their velocity for the time since."""
    first, last = int(np.ceil(t[0] / DT - 1e-6)), int(np.floor(t[-1] / DT + 1e-6))
    frames = np.arange(first, last + 1)
    i = np.searchsorted(t, frames * DT + 1e-6, side="right") - 1
    tau = np.clip(frames * DT - t[i], 0.0, None)
    out = {k: v[i] for k, v in cols.items()}
    out["x"] = out["x"] + out["vx"] * tau
    out["y"] = out["y"] + out["vy"] * tau
    return frames, out


def _carriageway(tr: pd.DataFrame, direction: int, upper, lower, rate: float, report):
    """The road table (vid, frame, lane, x, y, vx, vy, ax, ay, length, width) at 10 Hz of the
    vehicles of ``tr`` on one carriageway (None when none is left)."""
    if not len(tr):
        return None
    marks = upper if direction == 1 else lower
    n_lanes = len(marks) - 1
    s = -1.0 if direction == 1 else 1.0  # driving towards smaller image x on the upper one
    length, width = tr["width"].to_numpy(float), tr["height"].to_numpy(float)
    yc = tr["y"].to_numpy(float) + width / 2
    lat = marks[-1] - yc if direction == 1 else yc - marks[0]
    lon = -tr["x"].to_numpy(float) if direction == 1 else tr["x"].to_numpy(float) + length
    lid = tr["laneId"].to_numpy(int)
    lane = len(upper) + 1 - lid if direction == 1 else lid - (len(upper) + 1)
    lane = np.where((lane >= 1) & (lane <= n_lanes), lane, -1)
    edges = (marks[-1] - marks[::-1]) if direction == 1 else (marks - marks[0])
    # the lateral and longitudinal axes both turn with the carriageway's direction
    cols = {
        "x": lat,
        "y": lon,
        "vx": s * tr["yVelocity"].to_numpy(float),
        "vy": s * tr["xVelocity"].to_numpy(float),
        "ax": s * tr["yAcceleration"].to_numpy(float),
        "ay": s * tr["xAcceleration"].to_numpy(float),
        "length": length,
        "width": width,
        "lane": lane.astype(float),
        "marking_lane": np.searchsorted(edges, lat).astype(float),
    }
    vid, t = tr["id"].to_numpy(), tr["frame"].to_numpy(float) / rate
    parts = []
    cut = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1], True])
    for a, b in zip(cut[:-1], cut[1:], strict=True):
        if np.median(cols["vy"][a:b]) < 0:  # moving against its driving direction
            report.vehicles_against_direction += 1
            continue
        frames, st = _resampled(t[a:b], {k: v[a:b] for k, v in cols.items()})
        parts.append(pd.DataFrame({"vid": int(vid[a]), "frame": frames, **st}))
    if not parts:
        return None
    tab = pd.concat(parts, ignore_index=True)
    tab["lane"] = tab["lane"].astype(np.int64)
    on = tab["lane"] >= 1
    report.lane_id_disagreements += int((on & (tab["lane"] != tab["marking_lane"])).sum())
    return tab


def _recording_tables(rid: str, folder: Path, report, chunk_rows: int = CHUNK_ROWS):
    """Each carriageway's 10 Hz road table of one recording (``(direction, table, lanes,
    lane width)``), its tracks file read in chunks of whole vehicles."""
    rmeta = _csv(folder / f"{rid}_recordingMeta.csv", RECORDING_COLUMNS)
    rate = float(rmeta["frameRate"].iloc[0])
    if not rate > 0:
        raise SchemaError(f"{folder / f'{rid}_recordingMeta.csv'}: column 'frameRate': {rate}")
    upper, lower = _markings(rmeta, folder / f"{rid}_recordingMeta.csv")
    meta = _csv(folder / f"{rid}_tracksMeta.csv", META_COLUMNS, np.float64)
    side = meta.set_index("id")["drivingDirection"]
    path = folder / f"{rid}_tracks.csv"
    parts: dict[int, list] = {1: [], 2: []}
    for tr in _vehicle_chunks(path, chunk_rows):
        direction = tr["id"].map(side)
        if direction.isna().any():
            v = int(tr.loc[direction.isna(), "id"].iloc[0])
            raise SchemaError(f"{folder / f'{rid}_tracksMeta.csv'}: no row for vehicle {v} of "
                              f"{path.name}")  # fmt: skip
        report.vehicles += int(tr["id"].nunique())
        for d in (1, 2):
            tab = _carriageway(tr[direction.to_numpy() == d], d, upper, lower, rate, report)
            if tab is not None:
                parts[d].append(tab)
    report.recordings += 1
    for d, marks in ((1, upper), (2, lower)):
        if parts[d]:
            yield d, pd.concat(parts[d], ignore_index=True), len(marks) - 1, float(
                np.median(np.diff(marks)))  # fmt: skip


def _recording_scenarios(rid: str, folder: Path, site: str, stay, min_len, max_range, report,
                         chunk_rows: int = CHUNK_ROWS):  # fmt: skip
    """``(tracks, scenario row)`` of every scenario of one recording, both carriageways."""
    for d, tab, n_lanes, width in _recording_tables(rid, folder, report, chunk_rows):
        yield from _table_scenarios(tab, f"highd-{rid}-d{d}", rid, site, n_lanes, width, stay,
                                    min_len, max_range, report)  # fmt: skip


def _table_scenarios(tab, prefix, rid, site, n_lanes, width, stay, min_len, max_range, report):
    """``(tracks, scenario row)`` of every usable piece of every vehicle of one carriageway's
    road table."""
    rec = {c: tab[c].to_numpy(np.int64) for c in ("vid", "frame", "lane")}
    vals = tab[["x", "y", "vx", "vy", "ax", "ay", "length", "width"]].to_numpy(np.float64)
    ok = np.ones(len(tab), bool)
    by_frame = rows_by_frame(rec["frame"])
    cut = np.flatnonzero(np.r_[True, rec["vid"][1:] != rec["vid"][:-1], True])
    for a, b in zip(cut[:-1], cut[1:], strict=True):
        on = rec["lane"][a:b] >= 1
        for lo, hi, k, kind, la, lb in track_pieces(rec["lane"][a:b], on, stay, min_len, report):
            v, ref = int(rec["vid"][a]), int(rec["frame"][a + k])
            name = f"{prefix}-{v}-{ref}" + ("-keep" if kind == "keep" else "")
            near = np.arange(min(la, lb) - 1, max(la, lb) + 2)
            tracks = event_tracks(rec, vals, ok, by_frame, np.arange(a + lo, a + hi), near, name,
                                  ref, max_range)  # fmt: skip
            if kind == "keep":
                report.keeps += 1
            else:
                report.lane_changes_kept += 1
                setattr(report, f"lane_changes_{kind}", getattr(report, f"lane_changes_{kind}") + 1)
            yield tracks, scenario_row(name, kind, "highd", site, origin_lane=la, target_lane=lb,
                                       lane_x0=0.0, lane_width=width, n_lanes=n_lanes,
                                       recording=rid, ego_vehicle_id=v,
                                       reference_frame_id=ref)  # fmt: skip


def _scenarios_of(path, site, min_track_s, min_stay_s, max_range, progress, report, chunk_rows):
    """``(tracks, scenario row)`` of every scenario of every recording under ``path``."""
    from tqdm.auto import tqdm

    recs = highd_recordings(path)
    stay, min_len = int(round(min_stay_s / DT)), int(round(min_track_s / DT))
    for rid, folder in tqdm(recs, desc="highD", disable=not progress):
        yield from _recording_scenarios(rid, folder, site, stay, min_len, max_range, report,
                                        chunk_rows)  # fmt: skip


#: train, val and test shares of a highD import (by recording, else by scenario)
_FRACTIONS = (0.7, 0.15, 0.15)


def _split(scenarios: pd.DataFrame, seed: int) -> tuple[pd.DataFrame, dict]:
    """Train/val/test by recording, stratified by changes; by scenario where there are too
    few recordings to give every split one (and the meta says so)."""
    sc = scenarios.copy()
    sc["split"] = split_labels(scenarios, _FRACTIONS, seed, group="recording", stratify=True)
    meta = {"split_seed": seed, "split_fractions": list(_FRACTIONS)}
    if set(sc["split"]) >= {"train", "val", "test"}:
        return sc, meta
    sc["split"] = split_labels(scenarios, _FRACTIONS, seed)
    return sc, {**meta, "split": "assigned: by scenario (too few recordings to split by "
                                 "recording)"}  # fmt: skip


def read_highd(
    path: str | os.PathLike,
    site: str = "highd",
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    split_seed: int = 0,
    progress: bool = False,
    chunk_rows: int = CHUNK_ROWS,
) -> tuple[ScenarioSet, HighDReport]:
    """Every recording under ``path`` (see the module's docstring) as one scenario set, split by
    recording, and the report of what was kept and dropped. :func:`import_highd` writes the
    same set to a folder without holding it in memory."""
    report = HighDReport()
    tracks, rows = [], []
    for t, r in _scenarios_of(path, site, min_track_s, min_stay_s, max_range, progress, report,
                              chunk_rows):  # fmt: skip
        tracks.append(t)
        rows.append(r)
    if not rows:
        raise SchemaError(f"{path}: no scenario kept ({report.as_dict()})")
    sc, split_meta = _split(pd.DataFrame(rows), split_seed)
    meta = {"source": "highd", "report": report.as_dict(), **split_meta}
    sset = ScenarioSet(pd.concat(tracks, ignore_index=True), sc, meta, source=str(path))
    return sset, report


def import_highd(
    path: str | os.PathLike,
    out: str | os.PathLike,
    site: str = "highd",
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    split_seed: int = 0,
    progress: bool = False,
    chunk_rows: int = CHUNK_ROWS,
    part_size: int = 256,
) -> tuple[dict, HighDReport]:
    """:func:`read_highd` written straight to the scenario-set folder ``out``, ``part_size``
    scenarios at a time (:class:`~arnp_pyro.data.scenario_set.ScenarioWriter`): memory is that
    of one recording's 10 Hz road tables and one part, whatever the number of scenarios; the
    folder appears only when complete. Returns the kind counts and the report."""
    report = HighDReport()
    meta = {"source": "highd"}

    def finish(sc):
        sc, split_meta = _split(sc, split_seed)
        return sc, {**split_meta, "report": report.as_dict()}

    tracks, rows, counts = [], [], {}
    with ScenarioWriter(out, meta, finish=finish) as w:
        for t, r in _scenarios_of(path, site, min_track_s, min_stay_s, max_range, progress,
                                  report, chunk_rows):  # fmt: skip
            tracks.append(t)
            rows.append(r)
            counts[r["kind"]] = counts.get(r["kind"], 0) + 1
            if len(rows) >= part_size:
                w.write(ScenarioSet(pd.concat(tracks, ignore_index=True), pd.DataFrame(rows),
                                    meta, str(path)))  # fmt: skip
                tracks, rows = [], []
        if rows:
            w.write(ScenarioSet(pd.concat(tracks, ignore_index=True), pd.DataFrame(rows), meta,
                                str(path)))  # fmt: skip
        if not counts:
            raise SchemaError(f"{path}: no scenario kept ({report.as_dict()})")
    return counts, report
