"""Reader (and writer, for tests and round trips) of raw NGSIM vehicle trajectory files.

Formats (US DOT NGSIM):

* the 18-column whitespace files (``trajectories-0400-0415.txt``): Vehicle_ID, Frame_ID,
  Total_Frames, Global_Time, Local_X, Local_Y, Global_X, Global_Y, v_Length, v_Width, v_Class,
  v_Vel, v_Acc, Lane_ID, Preceding, Following, Space_Headway, Time_Headway;
* the combined CSV with a header: the same names plus Location, O_Zone, D_Zone, Int_ID,
  Section_ID, Direction, Movement (each location is processed as its own recording).

Processing: feet to metres; per-vehicle Savitzky-Golay smoothing of positions, with velocities and
accelerations from the smoothed fit (derivatives of the same local polynomial); lane changes
between adjacent main lanes (ramps and auxiliary lanes left out), stable for ``min_stay_s`` on both
sides; the crossing instant is the first frame with the new ``Lane_ID`` (``Local_X`` is the front
centre); the five neighbours at every frame (:mod:`arnp_pyro.data.neighbours`); the -10..+10 s
window; events too close to a vehicle's recorded edge are skipped and counted.

Memory: the file is parsed in chunks of ``chunksize`` rows and only eight columns are kept, in
compact dtypes (about 30 bytes a row), so a 1.5 GB file needs a few hundred MB at most.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

from .neighbours import FrameIndex, extract_event
from .schema import DT, ScenarioSet, SchemaError

__all__ = [
    "RAW_COLUMNS",
    "EXTRA_CSV_COLUMNS",
    "MAIN_LANES",
    "NgsimReport",
    "read_ngsim",
    "write_ngsim_raw",
    "render_worlds_ngsim",
]

FT = 0.3048
RAW_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
EXTRA_CSV_COLUMNS = (
    "Location",
    "O_Zone",
    "D_Zone",
    "Int_ID",
    "Section_ID",
    "Direction",
    "Movement",
)
_USED = (
    "Vehicle_ID",
    "Frame_ID",
    "Local_X",
    "Local_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "Lane_ID",
)
# main lanes per site (lane 1 is the leftmost); ramps / auxiliary lanes have higher numbers
MAIN_LANES = {"i80": (1, 2, 3, 4, 5, 6), "us101": (1, 2, 3, 4, 5), "default": (1, 2, 3, 4, 5, 6)}


@dataclass
class NgsimReport:
    """What a read kept and skipped, and why."""

    rows: int = 0
    vehicles: int = 0
    duplicate_rows_dropped: int = 0
    lane_changes_found: int = 0
    skipped_not_main_lanes: int = 0
    skipped_unstable: int = 0
    skipped_edge: int = 0
    skipped_short_vehicle: int = 0
    kept: int = 0
    locations: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _detect_header(path: Path) -> bool:
    with open(path, encoding="utf-8", errors="replace") as fh:
        first = fh.readline()
    if not first.strip():
        raise SchemaError(f"{path}: empty file")
    return "Vehicle_ID" in first


def _chunks(path: Path, has_header: bool, chunksize: int):
    if has_header:
        head = pd.read_csv(path, nrows=0)
        missing = [c for c in _USED if c not in head.columns]
        if missing:
            raise SchemaError(f"{path}: missing column(s) {missing} in the header")
        cols = list(_USED) + (["Location"] if "Location" in head.columns else [])
        reader = pd.read_csv(
            path, usecols=cols, chunksize=chunksize, dtype={"Location": str}, low_memory=False
        )
        offset = 2  # header line + 1-based
    else:
        reader = pd.read_csv(
            path,
            sep=r"\s+",
            header=None,
            chunksize=chunksize,
            engine="c",
            names=list(RAW_COLUMNS),
            usecols=list(_USED),
            on_bad_lines="error",
        )
        offset = 1
    start = 0
    try:
        for chunk in reader:
            yield start + offset, chunk
            start += len(chunk)
    except pd.errors.ParserError as e:
        raise SchemaError(f"{path}: cannot parse ({e})") from e


def _compact(path: Path, chunksize: int) -> dict[str, dict[str, np.ndarray]]:
    has_header = _detect_header(path)
    parts: dict[str, list[dict]] = {}
    for line0, chunk in _chunks(path, has_header, chunksize):
        for c in _USED:
            vals = pd.to_numeric(chunk[c], errors="coerce")
            bad = vals.isna().to_numpy()
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise SchemaError(
                    f"{path}: row {line0 + i} (line {line0 + i + (0 if has_header else 0)}), "
                    f"column '{c}': missing or not a number ({chunk[c].iloc[i]!r}); "
                    "truncated file?"
                )
            chunk[c] = vals
        locs = chunk["Location"].astype(str) if "Location" in chunk.columns else None
        keys = ["recording"] if locs is None else sorted(locs.unique())
        for key in keys:
            sub = chunk if locs is None else chunk[(locs == key).to_numpy()]
            parts.setdefault(key, []).append(
                {
                    "row": np.arange(len(chunk), dtype=np.int64)[
                        slice(None) if locs is None else (locs == key).to_numpy()
                    ]
                    + line0,
                    "vid": sub["Vehicle_ID"].to_numpy(np.int32),
                    "frame": sub["Frame_ID"].to_numpy(np.int32),
                    "x": (sub["Local_X"].to_numpy(np.float64) * FT).astype(np.float32),
                    "y": (sub["Local_Y"].to_numpy(np.float64) * FT).astype(np.float32),
                    "length": (sub["v_Length"].to_numpy(np.float64) * FT).astype(np.float32),
                    "width": (sub["v_Width"].to_numpy(np.float64) * FT).astype(np.float32),
                    "cls": sub["v_Class"].to_numpy(np.int8),
                    "lane": sub["Lane_ID"].to_numpy(np.int16),
                }
            )
    if not parts:
        raise SchemaError(f"{path}: no rows")
    return {k: {c: np.concatenate([p[c] for p in v]) for c in v[0]} for k, v in parts.items()}


def _check_units(path: Path, rec: dict) -> None:
    w = float(np.median(rec["width"]))
    if w < 1.2:
        raise SchemaError(
            f"{path}: column 'v_Width': median vehicle width {w:.2f} m after the feet-to-metres "
            "conversion; the file looks like metres, but NGSIM raw files are in feet"
        )
    if w > 4.0:
        raise SchemaError(f"{path}: column 'v_Width': median width {w:.1f} m is implausible")
    lanes = np.unique(rec["lane"])
    if len(lanes) >= 2:
        centres = np.array([np.median(rec["x"][rec["lane"] == ln]) for ln in lanes[:3]])
        spacing = np.median(np.abs(np.diff(centres)) / np.maximum(np.diff(lanes[:3]), 1))
        if spacing < 2.0:
            raise SchemaError(
                f"{path}: column 'Local_X': lanes {spacing:.1f} m apart after conversion from "
                "feet; the file looks like metres"
            )


def _dedupe(path: Path, rec: dict, report: NgsimReport) -> dict:
    order = np.lexsort((rec["frame"], rec["vid"]))
    rec = {k: v[order] for k, v in rec.items()}
    same = (rec["vid"][1:] == rec["vid"][:-1]) & (rec["frame"][1:] == rec["frame"][:-1])
    if same.any():
        idx = np.flatnonzero(same) + 1
        for c in ("x", "y", "lane"):
            diff = rec[c][idx] != rec[c][idx - 1]
            if diff.any():
                j = idx[np.flatnonzero(diff)[0]]
                raise SchemaError(
                    f"{path}: row {rec['row'][j]}: duplicate (Vehicle_ID, Frame_ID) = "
                    f"({rec['vid'][j]}, {rec['frame'][j]}) with a different '{c}'"
                )
        keep = np.ones(len(rec["vid"]), bool)
        keep[idx] = False
        report.duplicate_rows_dropped += int((~keep).sum())
        rec = {k: v[keep] for k, v in rec.items()}
    return rec


def _smooth(rec: dict, window_s: float, polyorder: int, report: NgsimReport):
    """Per-vehicle (and per contiguous segment) Savitzky-Golay states, [rows, 8]."""
    n = len(rec["vid"])
    vals = np.zeros((n, 8))
    ok = np.zeros(n, bool)
    win = int(round(window_s / DT)) | 1
    seg_break = np.r_[True, (rec["vid"][1:] != rec["vid"][:-1]) | (np.diff(rec["frame"]) != 1)]
    starts = np.flatnonzero(seg_break)
    stops = np.r_[starts[1:], n]
    for a, b in zip(starts, stops, strict=True):
        if b - a < win:
            report.skipped_short_vehicle += 1
            continue
        x = rec["x"][a:b].astype(np.float64)
        y = rec["y"][a:b].astype(np.float64)
        for c, (arr, d) in enumerate(((x, 0), (y, 0), (x, 1), (y, 1), (x, 2), (y, 2))):
            pos = (0, 1, 0, 1, 0, 1)[c]
            src = x if pos == 0 else y
            vals[a:b, c] = savgol_filter(src, win, polyorder, deriv=d, delta=DT, mode="interp")
            del arr
        vals[a:b, 6] = np.median(rec["length"][a:b])
        vals[a:b, 7] = np.median(rec["width"][a:b])
        ok[a:b] = True
    return vals, ok


def read_ngsim(
    path: str | os.PathLike,
    site: str | None = None,
    main_lanes: tuple[int, ...] | None = None,
    before_s: float = 10.0,
    after_s: float = 10.0,
    min_stay_s: float = 1.0,
    smoothing_window_s: float = 2.1,
    polyorder: int = 3,
    chunksize: int = 500_000,
    progress: bool = False,
) -> tuple[ScenarioSet, NgsimReport]:
    """Extract lane-change scenarios from a raw NGSIM trajectory file."""
    from tqdm.auto import tqdm

    path = Path(path)
    if not path.exists():
        raise SchemaError(f"{path}: no such file")
    name = path.name.lower()
    site = site or ("us101" if "101" in name else "i80" if "80" in name else "default")
    lanes_ok = set(main_lanes or MAIN_LANES.get(site, MAIN_LANES["default"]))
    report = NgsimReport()
    recs = _compact(path, chunksize)
    before = int(round(before_s / DT))
    after = int(round(after_s / DT))
    stay = int(round(min_stay_s / DT))
    frames_out, rows = [], []
    for loc, rec in recs.items():
        report.locations.append(loc)
        report.rows += len(rec["vid"])
        _check_units(path, rec)
        rec = _dedupe(path, rec, report)
        report.vehicles += len(np.unique(rec["vid"]))
        vals, ok = _smooth(rec, smoothing_window_s, polyorder, report)
        index = FrameIndex(rec["vid"][ok], rec["frame"][ok], rec["lane"][ok], vals[ok])
        vid, fr, lane = rec["vid"], rec["frame"], rec["lane"]
        change = np.flatnonzero((vid[1:] == vid[:-1]) & (lane[1:] != lane[:-1])) + 1
        loc_tag = "" if loc == "recording" else f"{loc}-"
        for k in tqdm(change, disable=not progress, desc=f"lane changes {loc}", unit="lc"):
            report.lane_changes_found += 1
            la, lb = int(lane[k - 1]), int(lane[k])
            if la not in lanes_ok or lb not in lanes_ok or abs(la - lb) != 1:
                report.skipped_not_main_lanes += 1
                continue
            v = vid[k]
            lo, hi = k - stay, k + stay
            if (
                lo < 0
                or hi > len(vid)
                or (vid[lo:hi] != v).any()
                or (lane[lo:k] != la).any()
                or (lane[k:hi] != lb).any()
            ):
                report.skipped_unstable += 1
                continue
            a, b = k - before, k + after
            if (
                a < 0
                or b >= len(vid)
                or vid[a] != v
                or vid[b] != v
                or fr[b] - fr[a] != before + after
                or not ok[a : b + 1].all()
            ):
                report.skipped_edge += 1
                continue
            sid = f"ngsim-{site}-{loc_tag}{int(v)}-{int(fr[k])}"
            win = fr[a : b + 1].astype(np.int64)
            t = np.round((win - fr[k]) * DT, 6)
            frames_out.append(extract_event(index, v, la, lb, win, t, sid))
            rows.append(
                {
                    "scenario_id": sid,
                    "direction": "left" if lb < la else "right",
                    "source": f"ngsim-{site}",
                    "site": f"{site}{'-' + loc if loc_tag else ''}",
                    "split": "",
                    "ego_vehicle_id": int(v),
                    "crossing_frame_id": int(fr[k]),
                }
            )
            report.kept += 1
    if not rows:
        raise SchemaError(
            f"{path}: no usable lane change (found {report.lane_changes_found}, "
            f"edge {report.skipped_edge}, unstable {report.skipped_unstable}, "
            f"not main lanes {report.skipped_not_main_lanes})"
        )
    meta = {
        "reader": "ngsim",
        "file": str(path),
        "site": site,
        "report": report.as_dict(),
        "smoothing": {"method": "savgol", "window_s": smoothing_window_s, "polyorder": polyorder},
    }
    return ScenarioSet(
        pd.concat(frames_out, ignore_index=True), pd.DataFrame(rows), meta, str(path)
    ), report


def write_ngsim_raw(df: pd.DataFrame, path: str | os.PathLike, header: bool = False) -> None:
    """Write a table with the 18 RAW_COLUMNS (SI units already converted to feet) as NGSIM."""
    from .schema import atomic_write_bytes

    missing = [c for c in RAW_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"missing NGSIM column(s) {missing}")
    if header:
        text = df.to_csv(index=False)
    else:
        text = df.loc[:, list(RAW_COLUMNS)].to_csv(
            sep=" ", header=False, index=False, float_format="%.3f"
        )
    atomic_write_bytes(path, text.encode())


def render_worlds_ngsim(worlds, cfg) -> pd.DataFrame:
    """Simulated worlds as one NGSIM raw table (feet), each world on its own frame range."""
    from .simulator import LANE_WIDTH, world_states

    out = []
    vid0 = 1
    for i, (_, w) in enumerate(worlds):
        st = world_states(w, cfg, i)
        steps, n = w.x.shape
        frame0 = 1 + i * (steps + 500)
        lanes = (np.floor(st["x"] / LANE_WIDTH) + 1).astype(np.int64)
        lanes[:, w.ego] = w.lane_ids()[:, w.ego]
        for j in range(n):
            fr = frame0 + np.arange(steps)
            out.append(
                pd.DataFrame(
                    {
                        "Vehicle_ID": vid0 + j,
                        "Frame_ID": fr,
                        "Total_Frames": steps,
                        "Global_Time": fr * 100 + 1_113_433_000_000,
                        "Local_X": st["x"][:, j] / FT,
                        "Local_Y": st["y"][:, j] / FT,
                        "Global_X": st["x"][:, j] / FT,
                        "Global_Y": st["y"][:, j] / FT,
                        "v_Length": w.length[j] / FT,
                        "v_Width": w.width[j] / FT,
                        "v_Class": np.where(w.length[j] > 9, 3, 2),
                        "v_Vel": st["vy"][:, j] / FT,
                        "v_Acc": st["ay"][:, j] / FT,
                        "Lane_ID": lanes[:, j],
                        "Preceding": 0,
                        "Following": 0,
                        "Space_Headway": 0.0,
                        "Time_Headway": 0.0,
                    }
                )
            )
        vid0 += n
    return pd.concat(out, ignore_index=True)
