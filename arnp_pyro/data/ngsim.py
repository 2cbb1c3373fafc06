"""Reader (and writer, for tests and round trips) of raw NGSIM vehicle trajectory files.

Formats (US DOT NGSIM):

* the 18-column whitespace files (``trajectories-0400-0415.txt``): Vehicle_ID, Frame_ID,
  Total_Frames, Global_Time, Local_X, Local_Y, Global_X, Global_Y, v_Length, v_Width, v_Class,
  v_Vel, v_Acc, Lane_ID, Preceding, Following, Space_Headway, Time_Headway;
* the combined CSV with a header: the same names plus Location, O_Zone, D_Zone, Int_ID,
  Section_ID, Direction, Movement (each location is processed as its own recording).

Processing: feet to metres; per-vehicle *causal* Savitzky-Golay smoothing: the state at a frame
is the value and derivatives, at that frame, of a polynomial fitted to the last
``smoothing_window_s`` of positions (a centred window would let up to a second of the future into
every "observed" state, so the first frames of each track, without a full past window, are
dropped); lane changes between adjacent main lanes (ramps and auxiliary lanes left out), stable
for ``min_stay_s`` on both sides; the crossing instant is the first frame with the new
``Lane_ID`` (``Local_X`` is the front centre); lane-keeping windows (a vehicle on one main lane
for the whole window, one every ``keep_every_s`` of its track); the -10..+10 s window; events too
close to a vehicle's recorded edge are skipped and counted. Each scenario holds the ego and every
vehicle seen within ``max_range`` on the ego's lanes and the lanes beside them, as agent tracks;
roles are computed later, at t0 (:mod:`arnp_pyro.data.tasks`).

Memory: the file is parsed in chunks of ``chunksize`` rows and only eight columns are kept, in
compact dtypes (about 30 bytes a row), so a 1.5 GB file needs a few hundred MB at most.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import savgol_coeffs

from .schema import DT, ScenarioSet, SchemaError, scenario_row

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
# what each used column may hold (feet, ids, frames): anything else is refused with its row
_INTEGER_COLUMNS = ("Vehicle_ID", "Frame_ID", "v_Class", "Lane_ID")
_RANGES = {
    "Vehicle_ID": (0, 2**31 - 1),
    "Frame_ID": (0, 2**31 - 1),
    "v_Class": (0, 100),
    "Lane_ID": (0, 1000),
    "Local_X": (-1e5, 1e5),
    "Local_Y": (-1e6, 1e6),
    "v_Length": (0, 1000),
    "v_Width": (0, 100),
}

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
    keep_windows_found: int = 0
    keep_windows: int = 0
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
        try:
            head = pd.read_csv(path, nrows=0)
        except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as e:
            raise SchemaError(f"{path}: cannot parse the header ({type(e).__name__}: {e})") from e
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
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as e:
        if isinstance(e, SchemaError):
            raise
        raise SchemaError(
            f"{path}: cannot parse near row {start + offset} ({type(e).__name__}: {e})"
        ) from e


def _compact(path: Path, chunksize: int) -> dict[str, dict[str, np.ndarray]]:
    has_header = _detect_header(path)
    parts: dict[str, list[dict]] = {}
    for line0, chunk in _chunks(path, has_header, chunksize):
        for c in _USED:
            vals = pd.to_numeric(chunk[c], errors="coerce")
            a = vals.to_numpy(dtype=float, copy=True)
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise SchemaError(
                    f"{path}: row {line0 + i}, column '{c}': missing, infinite or not a number "
                    f"({chunk[c].iloc[i]!r}); truncated file?"
                )
            lo, hi = _RANGES.get(c, (-1e7, 1e7))
            bad = (a < lo) | (a > hi)
            if c in _INTEGER_COLUMNS:
                bad |= a != np.round(a)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                kind = "an integer" if c in _INTEGER_COLUMNS else "a number"
                raise SchemaError(
                    f"{path}: row {line0 + i}, column '{c}': {chunk[c].iloc[i]!r} is not "
                    f"{kind} in [{lo:g}, {hi:g}]"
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
    if not parts or not any(len(p["vid"]) for v in parts.values() for p in v):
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


def _trailing(x: np.ndarray, win: int, polyorder: int, deriv: int) -> np.ndarray:
    """Value (or derivative) at each frame of the polynomial fitted to the last ``win`` frames;
    the first ``win - 1`` frames get NaN (no full past window)."""
    c = savgol_coeffs(win, polyorder, deriv=deriv, delta=DT, pos=win - 1, use="dot")
    out = np.full(len(x), np.nan)
    out[win - 1 :] = np.lib.stride_tricks.sliding_window_view(x, win) @ c
    return out


def _smooth(rec: dict, window_s: float, polyorder: int, report: NgsimReport):
    """Per-vehicle (and per contiguous segment) causal Savitzky-Golay states, [rows, 8]."""
    n = len(rec["vid"])
    vals = np.zeros((n, 8))
    ok = np.zeros(n, bool)
    win = int(round(window_s / DT)) | 1
    seg_break = np.r_[True, (rec["vid"][1:] != rec["vid"][:-1]) | (np.diff(rec["frame"]) != 1)]
    starts = np.flatnonzero(seg_break)
    stops = np.r_[starts[1:], n]
    for a, b in zip(starts, stops, strict=True):
        if b - a < 2 * win:
            report.skipped_short_vehicle += 1
            continue
        x = rec["x"][a:b].astype(np.float64)
        y = rec["y"][a:b].astype(np.float64)
        for c, (src, d) in enumerate(((x, 0), (y, 0), (x, 1), (y, 1), (x, 2), (y, 2))):
            vals[a:b, c] = _trailing(src, win, polyorder, d)
        vals[a:b, 6] = np.median(rec["length"][a:b])
        vals[a:b, 7] = np.median(rec["width"][a:b])
        ok[a + win - 1 : b] = True
    vals[~ok] = 0.0
    return vals, ok


def _lane_geometry(rec: dict, lanes_ok: set) -> tuple[float, float, int]:
    """(x of lane 1's left marking, lane width, number of main lanes) from lane medians."""
    ids = sorted(ln for ln in np.unique(rec["lane"]) if ln in lanes_ok)
    if len(ids) < 2:
        return 0.0, 3.66, len(ids)
    centres = np.array([np.median(rec["x"][rec["lane"] == ln]) for ln in ids])
    w = float(np.median(np.diff(centres) / np.diff(ids)))
    return float(centres[0] - (ids[0] - 0.5) * w), w, int(max(ids))


def rows_by_frame(frames: np.ndarray) -> dict[int, np.ndarray]:
    """Row indices of each frame number."""
    order = np.argsort(frames, kind="stable")
    fs = frames[order]
    cut = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1], True])
    return {int(fs[cut[i]]): order[cut[i] : cut[i + 1]] for i in range(len(cut) - 1)}


def _event_tracks(rec, vals, ok, by_frame, ego_rows, lanes, sid, frame0, max_range):
    """Tracks of the ego rows and of every vehicle on ``lanes`` within ``max_range``."""
    frames = rec["frame"][ego_rows]
    parts = [ego_rows]
    for f, r in zip(frames, ego_rows, strict=True):
        rows = by_frame.get(int(f))
        if rows is None:
            continue
        near = (
            ok[rows]
            & (rec["vid"][rows] != rec["vid"][r])
            & np.isin(rec["lane"][rows], lanes)
            & (np.abs(vals[rows, 1] - vals[r, 1]) <= max_range)
        )
        parts.append(rows[near])
    idx = np.concatenate(parts)
    return pd.DataFrame(
        {
            "scenario_id": sid,
            "agent_id": rec["vid"][idx].astype(np.int64),
            "is_ego": rec["vid"][idx] == rec["vid"][ego_rows[0]],
            "frame": rec["frame"][idx].astype(np.int64),
            "t": np.round((rec["frame"][idx].astype(np.int64) - frame0) * DT, 6),
            "x": vals[idx, 0],
            "y": vals[idx, 1],
            "vx": vals[idx, 2],
            "vy": vals[idx, 3],
            "ax": vals[idx, 4],
            "ay": vals[idx, 5],
            "length": vals[idx, 6],
            "width": vals[idx, 7],
            "lane_id": rec["lane"][idx].astype(np.int64),
        }
    )


def _window_ok(vid, fr, ok, k, before, after) -> bool:
    a, b = k - before, k + after
    return (
        a >= 0
        and b < len(vid)
        and vid[a] == vid[k] == vid[b]
        and fr[b] - fr[a] == before + after
        and bool(ok[a : b + 1].all())
    )


def read_ngsim(
    path: str | os.PathLike,
    site: str | None = None,
    main_lanes: tuple[int, ...] | None = None,
    before_s: float = 10.0,
    after_s: float = 10.0,
    min_stay_s: float = 1.0,
    smoothing_window_s: float = 2.1,
    polyorder: int = 2,
    keep_windows: bool = True,
    keep_every_s: float = 20.0,
    keeps_per_change: float | None = 1.0,
    seed: int = 0,
    max_range: float = 150.0,
    chunksize: int = 500_000,
    progress: bool = False,
) -> tuple[ScenarioSet, NgsimReport]:
    """Extract lane-change and lane-keeping scenarios from a raw NGSIM trajectory file.

    Lane keeping is most of real traffic: of the keep windows found, at most ``keeps_per_change``
    per kept lane change are kept (drawn with ``seed``; ``None`` keeps them all); the report
    counts both.
    """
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
    keep_step = max(1, int(round(keep_every_s / DT)))
    tracks, rows = [], []
    for loc, rec in recs.items():
        report.locations.append(loc)
        report.rows += len(rec["vid"])
        _check_units(path, rec)
        rec = _dedupe(path, rec, report)
        report.vehicles += len(np.unique(rec["vid"]))
        vals, ok = _smooth(rec, smoothing_window_s, polyorder, report)
        x0, width, n_lanes = _lane_geometry(rec, lanes_ok)
        by_frame = rows_by_frame(rec["frame"])
        vid, fr, lane = rec["vid"], rec["frame"], rec["lane"]
        loc_tag = "" if loc == "recording" else f"{loc}-"
        events = []
        change = np.flatnonzero((vid[1:] == vid[:-1]) & (lane[1:] != lane[:-1])) + 1
        for k in change:
            report.lane_changes_found += 1
            la, lb = int(lane[k - 1]), int(lane[k])
            if la not in lanes_ok or lb not in lanes_ok or abs(la - lb) != 1:
                report.skipped_not_main_lanes += 1
                continue
            lo, hi = k - stay, k + stay
            if (
                lo < 0
                or hi > len(vid)
                or (vid[lo:hi] != vid[k]).any()
                or (lane[lo:k] != la).any()
                or (lane[k:hi] != lb).any()
            ):
                report.skipped_unstable += 1
                continue
            if not _window_ok(vid, fr, ok, k, before, after):
                report.skipped_edge += 1
                continue
            events.append((k, "left" if lb < la else "right", la, lb))
        if keep_windows:
            starts = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1]])
            stops = np.r_[starts[1:], len(vid)]
            for a, b in zip(starts, stops, strict=True):
                for k in range(a + before + keep_step // 2, b - after, keep_step):
                    ln = int(lane[k])
                    if ln in lanes_ok and _window_ok(vid, fr, ok, k, before, after):
                        if (lane[k - before : k + after + 1] == ln).all():
                            events.append((k, "keep", ln, ln))
        keeps = [e for e in events if e[1] == "keep"]
        changes = [e for e in events if e[1] != "keep"]
        report.keep_windows_found += len(keeps)
        if keeps_per_change is not None and len(keeps) > keeps_per_change * len(changes):
            rng = np.random.default_rng(seed)
            pick = rng.choice(len(keeps), int(keeps_per_change * len(changes)), replace=False)
            keeps = [keeps[i] for i in sorted(pick)]
        events = changes + keeps
        for k, kind, la, lb in tqdm(events, disable=not progress, desc=f"scenarios {loc}"):
            v = int(vid[k])
            sid = f"ngsim-{site}-{loc_tag}{v}-{int(fr[k])}" + ("-keep" if kind == "keep" else "")
            lanes = np.arange(min(la, lb) - 1, max(la, lb) + 2)
            ego_rows = np.arange(k - before, k + after + 1)
            tracks.append(
                _event_tracks(rec, vals, ok, by_frame, ego_rows, lanes, sid, int(fr[k]), max_range)
            )
            rows.append(
                scenario_row(
                    sid,
                    kind,
                    f"ngsim-{site}",
                    f"{site}{'-' + loc if loc_tag else ''}",
                    origin_lane=la,
                    target_lane=lb,
                    lane_x0=x0,
                    lane_width=width,
                    n_lanes=n_lanes,
                    recording=f"{path.name}{':' + loc if loc_tag else ''}",
                    ego_vehicle_id=v,
                    reference_frame_id=int(fr[k]),
                )
            )
            if kind == "keep":
                report.keep_windows += 1
            else:
                report.kept += 1
    if not rows:
        raise SchemaError(
            f"{path}: no usable lane change or lane-keeping window (changes found "
            f"{report.lane_changes_found}, edge {report.skipped_edge}, unstable "
            f"{report.skipped_unstable}, not main lanes {report.skipped_not_main_lanes})"
        )
    meta = {
        "reader": "ngsim",
        "file": str(path),
        "site": site,
        "report": report.as_dict(),
        "smoothing": {
            "method": "causal savgol (polynomial fitted to the past window, read at its end)",
            "window_s": smoothing_window_s,
            "polyorder": polyorder,
        },
    }
    return ScenarioSet(
        pd.concat(tracks, ignore_index=True), pd.DataFrame(rows), meta, str(path)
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
