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

Memory is bounded by the traffic of a few minutes, not by the file. The file is parsed in chunks
of ``chunksize`` rows; eight columns are kept, in compact dtypes (35 bytes a row), and spilled
to temporary files, one per location and ``bucket_s`` of frames, with running counts for the
location's medians (vehicle width, lane centres: exact medians of the values rounded to the
millimetre). Then each bucket is read with a margin of frames on both sides (an event's window,
the smoothing window and a margin for segments cut at its edge), its events found, and, once the
lane keeps are drawn, their tracks built from the same windows: every value equals what a read
of the whole file at once would give. :func:`extract_ngsim` writes the tracks bucket by bucket
to the output's Parquet file. (A lane change across a gap in a track longer than the margin is
not counted in ``lane_changes_found``; it could never be kept.)
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.files import atomic_dir
from arnp_pyro.data.scenario_set import ScenarioSet
from arnp_pyro.data.schema import (
    DT,
    LANE_WIDTH,
    SCHEMA_VERSION,
    SchemaError,
    block_bounds,
    scenario_row,
    validate_scenarios,
    validate_tracks,
)

from .ngsim_rows import Location, check_units, spill

__all__ = [
    "MAIN_LANES",
    "NgsimReport",
    "NgsimOptions",
    "read_ngsim",
    "extract_ngsim",
    "event_tracks",
]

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
    # scenarios left out because their window does not lie in one block of the recording's
    # time, less half the gap at its edges (NgsimOptions.block_s, gap_s)
    dropped_at_blocks: int = 0
    lane_changes_dropped_at_blocks: int = 0
    locations: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _dedupe(path: Path, rec: dict, core=None) -> tuple[dict, int]:
    """Drop identical repeats of a (Vehicle_ID, Frame_ID) row of sorted records, refuse
    conflicting ones; returns the records and the number of dropped rows in ``core`` frames."""
    same = (rec["vid"][1:] == rec["vid"][:-1]) & (rec["frame"][1:] == rec["frame"][:-1])
    if not same.any():
        return rec, 0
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
    fr = rec["frame"][idx]
    n = len(idx) if core is None else int(((fr >= core[0]) & (fr < core[1])).sum())
    return {k: v[keep] for k, v in rec.items()}, n


def _trailing(x: np.ndarray, win: int, polyorder: int, deriv: int) -> np.ndarray:
    """Value (or derivative) at each frame of the polynomial fitted to the last ``win`` frames;
    the first ``win - 1`` frames get NaN (no full past window)."""
    from scipy.signal import savgol_coeffs  # here: scipy.signal takes 0.7 s to import

    c = savgol_coeffs(win, polyorder, deriv=deriv, delta=DT, pos=win - 1, use="dot")
    out = np.full(len(x), np.nan)
    out[win - 1 :] = np.lib.stride_tricks.sliding_window_view(x, win) @ c
    return out


def _segments(rec: dict, win: int):
    """(start, stop, long enough) of every run of consecutive frames of one vehicle."""
    n = len(rec["vid"])
    brk = np.r_[True, (rec["vid"][1:] != rec["vid"][:-1]) | (np.diff(rec["frame"]) != 1)]
    starts = np.flatnonzero(brk)
    stops = np.r_[starts[1:], n]
    return starts, stops, (stops - starts) >= 2 * win


def _observed(rec: dict, win: int, core, report: NgsimReport | None) -> np.ndarray:
    """Rows with a full past smoothing window on a long enough segment; segments too short are
    counted once, in the bucket of their first frame."""
    ok = np.zeros(len(rec["vid"]), bool)
    starts, stops, long = _segments(rec, win)
    for a, b in zip(starts[long], stops[long], strict=True):
        ok[a + win - 1 : b] = True
    if report is not None:
        f0 = rec["frame"][starts[~long]]
        report.skipped_short_vehicle += int(((f0 >= core[0]) & (f0 < core[1])).sum())
    return ok


def _smooth(rec: dict, win: int, polyorder: int) -> np.ndarray:
    """Per-vehicle (and per contiguous segment) causal Savitzky-Golay states, [rows, 8]
    (x, y, vx, vy, ax, ay, length, width; zero where not observed)."""
    vals = np.zeros((len(rec["vid"]), 8))
    starts, stops, long = _segments(rec, win)
    for a, b in zip(starts[long], stops[long], strict=True):
        x = rec["x"][a:b].astype(np.float64)
        y = rec["y"][a:b].astype(np.float64)
        for c, (src, d) in enumerate(((x, 0), (y, 0), (x, 1), (y, 1), (x, 2), (y, 2))):
            vals[a:b, c] = _trailing(src, win, polyorder, d)
        vals[a:b, 6] = np.median(rec["length"][a:b])
        vals[a:b, 7] = np.median(rec["width"][a:b])
        vals[a : a + win - 1] = 0.0
    return vals


def _lane_geometry(loc: Location, lanes_ok: set) -> tuple[float, float, int]:
    """(x of lane 1's left marking, lane width, number of main lanes) from lane medians."""
    ids = sorted(ln for ln in loc.lane_x_mm if ln in lanes_ok)
    if len(ids) < 2:
        return 0.0, LANE_WIDTH, len(ids)
    centres = np.array([loc.lane_centre(ln) for ln in ids])
    w = float(np.median(np.diff(centres) / np.diff(ids)))
    return float(centres[0] - (ids[0] - 0.5) * w), w, int(max(ids))


def rows_by_frame(frames: np.ndarray) -> dict[int, np.ndarray]:
    """Row indices of each frame number."""
    order = np.argsort(frames, kind="stable")
    fs = frames[order]
    cut = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1], True])
    return {int(fs[cut[i]]): order[cut[i] : cut[i + 1]] for i in range(len(cut) - 1)}


def event_tracks(rec, vals, ok, by_frame, ego_rows, lanes, sid, frame0, max_range):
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


@dataclass(frozen=True)
class _Plan:
    """The frame counts of one extraction (from the seconds of :func:`read_ngsim`)."""

    before: int
    after: int
    stay: int
    win: int
    keep_step: int
    bucket: int

    @property
    def margin(self) -> int:
        """Frames loaded on each side of a bucket: an event's window, its smoothing window and
        a segment cut at the margin's edge (too short to be kept there) never reach the
        bucket's own events, so every window gives the values the whole file would."""
        return max(self.before, self.after) + 2 * self.win + self.stay + 1


def _keys(rec: dict) -> np.ndarray:
    """One sortable int64 per row of records sorted by vehicle and frame."""
    return rec["vid"].astype(np.int64) << 32 | rec["frame"].astype(np.int64)


def _find(keys: np.ndarray, vid: int, frame: int) -> int | None:
    """The row of (vehicle, frame), given the :func:`_keys` of the records."""
    want = (int(vid) << 32) | int(frame)
    i = int(np.searchsorted(keys, want))
    return i if i < len(keys) and keys[i] == want else None


def _bucket_events(rec, ok, core, loc: Location, lanes_ok, plan: _Plan, report, keeps: bool):
    """(vehicle, frame, kind, origin, target) of the events whose crossing (or reference
    frame) lies in the ``core`` frames, counting what was found and skipped."""
    vid, fr, lane = rec["vid"], rec["frame"], rec["lane"]
    in_core = (fr >= core[0]) & (fr < core[1])
    events = []
    change = np.flatnonzero((vid[1:] == vid[:-1]) & (lane[1:] != lane[:-1])) + 1
    for k in change[in_core[change]]:
        report.lane_changes_found += 1
        la, lb = int(lane[k - 1]), int(lane[k])
        if la not in lanes_ok or lb not in lanes_ok or abs(la - lb) != 1:
            report.skipped_not_main_lanes += 1
            continue
        lo, hi = k - plan.stay, k + plan.stay
        if (
            lo < 0
            or hi > len(vid)
            or (vid[lo:hi] != vid[k]).any()
            or (lane[lo:k] != la).any()
            or (lane[k:hi] != lb).any()
        ):
            report.skipped_unstable += 1
            continue
        if not _window_ok(vid, fr, ok, k, plan.before, plan.after):
            report.skipped_edge += 1
            continue
        events.append((int(vid[k]), int(fr[k]), "left" if lb < la else "right", la, lb))
    if not keeps:
        return events
    # lane keeping: one reference frame every keep_step frames of each track (counted from
    # the track's first frame in the file), never within before/after of its ends
    keys = _keys(rec)
    for v in np.unique(vid).tolist():
        first, last = loc.span[v]
        f0 = first + plan.before + plan.keep_step // 2
        lo = max(f0, f0 + -(-(core[0] - f0) // plan.keep_step) * plan.keep_step)
        for f in range(lo, min(core[1], last + 1 - plan.after), plan.keep_step):
            k = _find(keys, v, f)
            if k is None:
                continue
            ln = int(lane[k])
            if ln in lanes_ok and _window_ok(vid, fr, ok, k, plan.before, plan.after):
                if (lane[k - plan.before : k + plan.after + 1] == ln).all():
                    events.append((v, f, "keep", ln, ln))
    return events


def _choose_keeps(events: list, keeps_per_change, seed: int, report: NgsimReport) -> list:
    """Changes, then at most ``keeps_per_change`` keeps per change, each in (vehicle, frame)
    order (drawn with ``seed``)."""
    keeps = sorted(e for e in events if e[2] == "keep")
    changes = sorted(e for e in events if e[2] != "keep")
    report.keep_windows_found += len(keeps)
    if keeps_per_change is not None and len(keeps) > keeps_per_change * len(changes):
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(keeps), int(keeps_per_change * len(changes)), replace=False)
        keeps = [keeps[i] for i in sorted(pick)]
    report.kept += len(changes)
    report.keep_windows += len(keeps)
    return changes + keeps


def _scenario_id(site, loc_tag, v, f, kind) -> str:
    return f"ngsim-{site}-{loc_tag}{v}-{f}" + ("-keep" if kind == "keep" else "")


@dataclass(frozen=True)
class NgsimOptions:
    """The settings of :func:`read_ngsim` and :func:`extract_ngsim` (their keyword arguments).

    Lane keeping is most of real traffic: of the keep windows found (one every
    ``keep_every_s`` of a track), at most ``keeps_per_change`` per kept lane change are kept,
    drawn with ``seed`` (``None`` keeps them all). ``bucket_s`` of frames go to each spill file
    (in ``spill_dir``, a temporary folder by default)."""

    site: str | None = None  # i80, us101 or default; guessed from the file name when None
    main_lanes: tuple[int, ...] | None = None  # default: the site's (MAIN_LANES)
    before_s: float = 10.0
    after_s: float = 10.0
    min_stay_s: float = 1.0
    smoothing_window_s: float = 2.1
    polyorder: int = 2
    keep_windows: bool = True
    keep_every_s: float = 20.0
    keeps_per_change: float | None = 1.0
    seed: int = 0
    max_range: float = 150.0
    chunksize: int = 500_000
    progress: bool = False
    bucket_s: float = 300.0
    spill_dir: str | os.PathLike | None = None
    # split blocks: the recording's clock cut into blocks of block_s; a scenario belongs to the
    # block of its reference frame and is kept only when its whole window lies in that block,
    # less gap_s / 2 at each edge that borders another block (ScenarioSet.with_split then
    # splits by block and keeps vehicles apart)
    block_s: float = 180.0
    gap_s: float = 8.0

    def __post_init__(self):
        for name in ("before_s", "after_s", "min_stay_s", "smoothing_window_s", "keep_every_s",
                     "max_range", "bucket_s", "chunksize", "block_s"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.gap_s < self.block_s / 2:
            raise ValueError(f"gap_s={self.gap_s} must be >= 0 and under half of block_s")

    def plan(self) -> _Plan:
        p = _Plan(
            before=int(round(self.before_s / DT)),
            after=int(round(self.after_s / DT)),
            stay=int(round(self.min_stay_s / DT)),
            win=int(round(self.smoothing_window_s / DT)) | 1,
            keep_step=max(1, int(round(self.keep_every_s / DT))),
            bucket=1,
        )
        return replace(p, bucket=max(int(min(self.bucket_s / DT, 2**30)), p.margin))


@dataclass
class _Read:
    """One read in progress: the file, its site and main lanes, the frame plan, the report."""

    path: Path
    opts: NgsimOptions
    site: str
    lanes_ok: set
    plan: _Plan
    report: NgsimReport = field(default_factory=NgsimReport)

    @classmethod
    def open(cls, path, opts: NgsimOptions) -> _Read:
        path = Path(path)
        if not path.exists():
            raise SchemaError(f"{path}: no such file")
        name = path.name.lower()
        site = opts.site or ("us101" if "101" in name else "i80" if "80" in name else "default")
        lanes_ok = set(opts.main_lanes or MAIN_LANES.get(site, MAIN_LANES["default"]))
        return cls(path, opts, site, lanes_ok, opts.plan())

    def meta(self) -> dict:
        return {
            "reader": "ngsim",
            "file": str(self.path),
            "site": self.site,
            "report": self.report.as_dict(),
            "smoothing": {
                "method": "causal savgol (polynomial fitted to the past window, read at its end)",
                "window_s": self.opts.smoothing_window_s,
                "polyorder": self.opts.polyorder,
            },
        }

    def events(self, loc: Location) -> tuple[list, dict]:
        """Pass 2: the chosen events of a location and the bucket of each (no smoothing is
        needed to find them)."""
        plan, found = self.plan, []
        for b in sorted(loc.buckets):
            core = (b * plan.bucket, (b + 1) * plan.bucket)
            rec, dropped = _dedupe(self.path, loc.window(b, plan.bucket, plan.margin), core)
            self.report.duplicate_rows_dropped += dropped
            ok = _observed(rec, plan.win, core, self.report)
            found += [
                (b, *e)
                for e in _bucket_events(
                    rec, ok, core, loc, self.lanes_ok, plan, self.report, self.opts.keep_windows
                )  # fmt: skip
            ]
        bucket_of = {e[1:3]: e[0] for e in found}
        chosen = _choose_keeps(
            [e[1:] for e in found], self.opts.keeps_per_change, self.opts.seed, self.report
        )
        return chosen, bucket_of

    def in_blocks(self, loc: Location, chosen: list) -> tuple[list, dict]:
        """The chosen events whose window lies in the block of their reference frame, less
        half the gap at each edge that borders another block, and the block of each."""
        size = int(round(self.opts.block_s / DT))
        gap = int(round(self.opts.gap_s / DT))
        first = min(lo for lo, _ in loc.span.values())
        last = max(hi for _, hi in loc.span.values())
        kept, block = [], {}
        for e in chosen:
            v, f, kind = e[:3]
            b, start, stop = block_bounds(f, size, gap, first, last)
            if f - self.plan.before < start or f + self.plan.after >= stop:
                self.report.dropped_at_blocks += 1
                self.report.lane_changes_dropped_at_blocks += int(kind != "keep")
                continue
            kept.append(e)
            block[(v, f)] = f"{self._recording(loc)}-b{b}"
        return kept, block

    def _recording(self, loc: Location) -> str:
        """The recording's name: the file, and the location where the file holds several."""
        return f"{self.path.name}{':' + loc.name if loc.name != 'recording' else ''}"

    def rows(self, loc: Location, chosen: list, block: dict) -> list[dict]:
        """The scenarios-table rows of a location's chosen events (``block``: of each)."""
        x0, width, n_lanes = _lane_geometry(loc, self.lanes_ok)
        tag = "" if loc.name == "recording" else f"{loc.name}-"
        return [
            scenario_row(
                _scenario_id(self.site, tag, v, f, kind),
                kind,
                f"ngsim-{self.site}",
                f"{self.site}{'-' + loc.name if tag else ''}",
                origin_lane=la,
                target_lane=lb,
                lane_x0=x0,
                lane_width=width,
                n_lanes=n_lanes,
                recording=self._recording(loc),
                block=block[(v, f)],
                ego_vehicle_id=v,
                reference_frame_id=f,
            )
            for v, f, kind, la, lb in chosen
        ]

    def tracks(self, loc: Location, chosen: list, bucket_of: dict):
        """Pass 3: the scenario tracks of the chosen events, one table per bucket."""
        from tqdm.auto import tqdm

        plan, opts = self.plan, self.opts
        tag = "" if loc.name == "recording" else f"{loc.name}-"
        per_bucket: dict[int, list] = {}
        for e in chosen:
            per_bucket.setdefault(bucket_of[e[:2]], []).append(e)
        for b in tqdm(sorted(per_bucket), disable=not opts.progress, desc=f"buckets {loc.name}"):
            rec, _ = _dedupe(self.path, loc.window(b, plan.bucket, plan.margin))
            ok = _observed(rec, plan.win, None, None)
            vals = _smooth(rec, plan.win, opts.polyorder)
            by_frame = rows_by_frame(rec["frame"])
            keys = _keys(rec)
            parts = []
            for v, f, kind, la, lb in per_bucket[b]:
                k = _find(keys, v, f)
                lanes = np.arange(min(la, lb) - 1, max(la, lb) + 2)
                ego_rows = np.arange(k - plan.before, k + plan.after + 1)
                sid = _scenario_id(self.site, tag, v, f, kind)
                parts.append(
                    event_tracks(rec, vals, ok, by_frame, ego_rows, lanes, sid, f, opts.max_range)
                )
            yield pd.concat(parts, ignore_index=True)

    def run(self, emit) -> list[dict]:
        """Every pass over every location; ``emit(tracks)`` takes each bucket's scenario
        tracks. Returns the scenario rows."""
        rows = []
        with tempfile.TemporaryDirectory(prefix="arnp-ngsim-", dir=self.opts.spill_dir) as tmp:
            locs = spill(self.path, self.opts.chunksize, Path(tmp), self.plan.bucket)
            for name, loc in locs.items():
                self.report.locations.append(name)
                self.report.rows += loc.rows
                self.report.vehicles += len(loc.span)
                check_units(self.path, loc)
                chosen, bucket_of = self.events(loc)
                chosen, block = self.in_blocks(loc, chosen)
                rows += self.rows(loc, chosen, block)
                for tracks in self.tracks(loc, chosen, bucket_of):
                    emit(tracks)
        r = self.report
        if not rows:
            raise SchemaError(
                f"{self.path}: no usable lane change or lane-keeping window (changes found "
                f"{r.lane_changes_found}, edge {r.skipped_edge}, unstable "
                f"{r.skipped_unstable}, not main lanes {r.skipped_not_main_lanes})"
            )
        return rows


def read_ngsim(path: str | os.PathLike, **options) -> tuple[ScenarioSet, NgsimReport]:
    """Extract lane-change and lane-keeping scenarios from a raw NGSIM trajectory file
    (``options``: the fields of :class:`NgsimOptions`).

    The file is read in bounded memory (the module's docstring); the scenarios it returns are
    held in memory, where :func:`extract_ngsim` streams them to a folder instead.
    """
    read = _Read.open(path, NgsimOptions(**options))
    tracks: list[pd.DataFrame] = []
    rows = read.run(tracks.append)
    sset = ScenarioSet(
        pd.concat(tracks, ignore_index=True), pd.DataFrame(rows), read.meta(), str(read.path)
    )
    return sset, read.report


def extract_ngsim(
    path: str | os.PathLike, out: str | os.PathLike, **options
) -> tuple[dict, NgsimReport]:
    """:func:`read_ngsim` written straight to the scenario-set folder ``out`` (what
    :meth:`ScenarioSet.load` reads), one bucket's tracks at a time, so that memory does not
    grow with the file or with the number of scenarios; the folder appears only when complete.
    Returns the kind counts and the report."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    read = _Read.open(path, NgsimOptions(**options))
    with atomic_dir(out) as tmp:
        writer = None

        def emit(tracks: pd.DataFrame) -> None:
            nonlocal writer
            table = pa.Table.from_pandas(validate_tracks(tracks, read.path), preserve_index=False)
            if writer is None:
                writer = pq.ParquetWriter(tmp / "tracks.parquet", table.schema)
            writer.write_table(table)

        try:
            rows = read.run(emit)
        finally:
            if writer is not None:
                writer.close()
        scen = validate_scenarios(pd.DataFrame(rows), read.path)
        scen.to_parquet(tmp / "scenarios.parquet", index=False)
        meta = {**read.meta(), "schema_version": SCHEMA_VERSION}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    return {k: int(v) for k, v in scen["kind"].value_counts().items()}, read.report
