"""The rows of a raw NGSIM trajectory file, in bounded memory: the file read in chunks (with or
without its CSV header), each row checked against the published layout, converted from feet,
and spilled to disk by location and frame bucket (:class:`Location`), with its units checked.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.schema import (
    SchemaError,
)

__all__ = ["FT", "RAW_COLUMNS", "EXTRA_CSV_COLUMNS", "Location", "spill", "check_units"]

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


#: one row of the spill files: the eight used columns in compact dtypes, and the file row
_SPILL = np.dtype(
    [
        ("row", "<i8"),
        ("vid", "<i4"),
        ("frame", "<i4"),
        ("x", "<f4"),
        ("y", "<f4"),
        ("length", "<f4"),
        ("width", "<f4"),
        ("cls", "i1"),
        ("lane", "<i2"),
    ]
)


def _checked(path: Path, line0: int, chunk: pd.DataFrame) -> pd.DataFrame:
    """The used columns of a parsed chunk as numbers, refusing the first bad cell by row."""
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
    return chunk


def _records(line0: int, sub: pd.DataFrame, where: np.ndarray) -> np.ndarray:
    """Rows of one location of a chunk as :data:`_SPILL` records (feet to metres)."""
    out = np.empty(len(sub), _SPILL)
    out["row"] = where + line0
    out["vid"] = sub["Vehicle_ID"].to_numpy(np.int32)
    out["frame"] = sub["Frame_ID"].to_numpy(np.int32)
    for name, col in (("x", "Local_X"), ("y", "Local_Y"), ("length", "v_Length")):
        out[name] = (sub[col].to_numpy(np.float64) * FT).astype(np.float32)
    out["width"] = (sub["v_Width"].to_numpy(np.float64) * FT).astype(np.float32)
    out["cls"] = sub["v_Class"].to_numpy(np.int8)
    out["lane"] = sub["Lane_ID"].to_numpy(np.int16)
    return out


def _located_chunks(path: Path, chunksize: int):
    """(location, records) of every chunk of the file, checked; one location per recording."""
    has_header = _detect_header(path)
    for line0, chunk in _chunks(path, has_header, chunksize):
        chunk = _checked(path, line0, chunk)
        if "Location" not in chunk.columns:
            yield "recording", _records(line0, chunk, np.arange(len(chunk)))
            continue
        locs = chunk["Location"].astype(str).to_numpy()
        for key in sorted(set(locs)):
            m = locs == key
            yield key, _records(line0, chunk[m], np.flatnonzero(m))


def _add_counts(counter: Counter, values_m: np.ndarray) -> None:
    """Count values quantised to the millimetre (for exact medians of millimetre values)."""
    u, c = np.unique(
        np.round(values_m.astype(np.float64) * 1000).astype(np.int64), return_counts=True
    )
    counter.update(dict(zip(u.tolist(), c.tolist(), strict=True)))


def _counter_median(counter: Counter) -> float:
    """The median (the mean of the two middle values for an even count) of counted mm values, m."""
    keys = np.array(sorted(counter), dtype=np.int64)
    cum = np.cumsum([counter[k] for k in keys.tolist()])
    n = int(cum[-1])
    lo = keys[np.searchsorted(cum, (n - 1) // 2, side="right")]
    hi = keys[np.searchsorted(cum, n // 2, side="right")]
    return float(lo + hi) / 2000.0


@dataclass
class Location:
    """What the first pass keeps of one location: its spill folder and its statistics."""

    name: str
    folder: Path
    rows: int = 0
    buckets: set = field(default_factory=set)
    span: dict = field(default_factory=dict)  # vehicle id -> [first frame, last frame]
    width_mm: Counter = field(default_factory=Counter)
    lane_x_mm: dict = field(default_factory=dict)  # lane id -> Counter of x in mm

    def add(self, rec: np.ndarray, bucket_frames: int) -> None:
        if len(rec) == 0:
            return
        self.rows += len(rec)
        _add_counts(self.width_mm, rec["width"])
        for ln in np.unique(rec["lane"]).tolist():
            _add_counts(self.lane_x_mm.setdefault(ln, Counter()), rec["x"][rec["lane"] == ln])
        order = np.argsort(rec["vid"], kind="stable")
        vid, fr = rec["vid"][order], rec["frame"][order]
        cut = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1]])
        for v, lo, hi in zip(
            vid[cut].tolist(),
            np.minimum.reduceat(fr, cut).tolist(),
            np.maximum.reduceat(fr, cut).tolist(),
            strict=True,
        ):
            s = self.span.setdefault(v, [lo, hi])
            s[0], s[1] = min(s[0], lo), max(s[1], hi)
        bucket = rec["frame"] // bucket_frames
        order = np.argsort(bucket, kind="stable")  # file order kept within a bucket
        rec, bucket = rec[order], bucket[order]
        cut = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1], True])
        for i in range(len(cut) - 1):
            b = int(bucket[cut[i]])
            with open(self.folder / f"{b}.bin", "ab") as fh:
                rec[cut[i] : cut[i + 1]].tofile(fh)
            self.buckets.add(b)

    def lane_centre(self, lane: int) -> float:
        return _counter_median(self.lane_x_mm[lane])

    def window(self, b: int, bucket_frames: int, margin: int) -> dict[str, np.ndarray]:
        """The rows of frames [b B - margin, (b + 1) B + margin), sorted by vehicle and frame."""
        parts = [
            np.fromfile(self.folder / f"{k}.bin", dtype=_SPILL)
            for k in (b - 1, b, b + 1)
            if k in self.buckets
        ]
        rec = np.concatenate(parts)
        lo, hi = b * bucket_frames - margin, (b + 1) * bucket_frames + margin
        rec = rec[(rec["frame"] >= lo) & (rec["frame"] < hi)]
        rec = rec[np.lexsort((rec["frame"], rec["vid"]))]
        return {name: rec[name] for name in _SPILL.names}


def spill(path: Path, chunksize: int, folder: Path, bucket_frames: int) -> dict[str, Location]:
    """First pass: every row to the spill file of its location and frame bucket."""
    locs: dict[str, Location] = {}
    for key, rec in _located_chunks(path, chunksize):
        if key not in locs:
            sub = folder / f"loc{len(locs)}"
            sub.mkdir()
            locs[key] = Location(key, sub)
        locs[key].add(rec, bucket_frames)
    if not locs or not any(loc.rows for loc in locs.values()):
        raise SchemaError(f"{path}: no rows")
    return locs


def check_units(path: Path, loc: Location) -> None:
    w = _counter_median(loc.width_mm)
    if w < 1.2:
        raise SchemaError(
            f"{path}: column 'v_Width': median vehicle width {w:.2f} m after the feet-to-metres "
            "conversion; the file looks like metres, but NGSIM raw files are in feet"
        )
    if w > 4.0:
        raise SchemaError(f"{path}: column 'v_Width': median width {w:.1f} m is implausible")
    lanes = np.array(sorted(loc.lane_x_mm))
    if len(lanes) >= 2:
        centres = np.array([loc.lane_centre(int(ln)) for ln in lanes[:3]])
        spacing = np.median(np.abs(np.diff(centres)) / np.maximum(np.diff(lanes[:3]), 1))
        if spacing < 2.0:
            raise SchemaError(
                f"{path}: column 'Local_X': lanes {spacing:.1f} m apart after conversion from "
                "feet; the file looks like metres"
            )
