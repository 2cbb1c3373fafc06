"""Reader of CommonRoad scenario files (XML, format 2020a and later) through ``commonroad-io``.

CommonRoad is the format of the field's motion-planning benchmark; its converters turn highD,
inD, exiD and NGSIM into it. A file holds a lanelet map (lanelets with left/right bounds and
adjacency links) and every vehicle seen as a ``dynamicObstacle`` (shape, and states at
``timeStepSize`` steps: centre position, orientation, speed, acceleration).

What the reader does, step by step:

1. **Lanes** (:func:`lane_numbers`): a lanelet's lane number is one more than the number of
   same-direction ``adjacentLeft`` links to its left (1 = leftmost). Lanelets with no
   same-direction neighbour at all, on a map that has parallel lanes, are ramps (numbered one
   past the last lane). Lanes that are not main lanes of the site (US-101: lanes 1-5, as NGSIM
   numbers them; elsewhere every parallel lane) are auxiliary lanes (US-101: lane 6).
2. **Road frame** (:class:`RoadFrame`): a curvilinear frame along the left bound of lane 1
   (its lanelets chained through ``successor`` links, resampled every 0.5 m and smoothed with a
   Gaussian of 2 m so that its heading is continuous). A point's longitudinal coordinate ``y``
   is the arc length of its nearest point on that line (the line's ends extended straight), its
   lateral coordinate ``x`` the signed distance from it, positive to the right: ``x`` is the
   distance from lane 1's left marking, as in the rest of the project.
3. **Vehicles**: CommonRoad positions are shape centres; the schema's are front centres, so
   each state moves ``length / 2`` forward along its recorded orientation before projecting
   (on the NGSIM files this gives back the data's own front centre: a centre moved along a
   noisy orientation would be smoother laterally, 0.014 m against 0.040 m second differences,
   but it is not the point the positions and lanes were measured at). The lane of a state is
   the lane of the lanelet holding its front centre (``find_lanelet_by_position``), -1 off the
   map.
   Velocities are the recorded speed and orientation, rotated into the road
   frame (``vx = v sin(psi - theta)``, ``vy = v cos(theta - psi) / (1 + kappa x)`` with the
   road's heading ``psi`` and signed curvature ``kappa``); the report gives their RMS difference
   from backward finite differences of the projected positions. ``ay`` is the recorded
   acceleration along the road, ``ax`` the backward difference of ``vx`` (nothing after a frame
   enters its states).
4. **Every vehicle is an ego in turn** (as NGSIM benchmarks do): each vehicle's longest run of
   frames on the main and auxiliary lanes is cut between lane changes (at the midpoint between
   two changes). A piece with one change between adjacent lanes held at least ``min_stay_s`` on
   both sides becomes a ``left`` / ``right`` scenario with ``t = 0`` at the first frame on the new
   lane; a piece without a change becomes a ``keep`` with ``t = 0`` at its middle frame; pieces
   shorter than ``min_track_s`` and unstable changes are skipped and counted. Each scenario holds
   every other vehicle seen within ``max_range`` on the ego's lanes and the lanes beside them.
5. **Split by map**: vehicles of one file share traffic, and CommonRoad files with the same map
   id (``USA_US101-10_1`` and ``USA_US101-10_4``) come from the same recording, so train / val /
   test are assigned per map id, stratified by lane changes (:meth:`ScenarioSet.with_split`
   with ``group="map", stratify=True``).

Errors name the file and the XML element (``dynamicObstacle id=...``, ``lanelet id=...``).
"""

from __future__ import annotations

import logging
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.scenario_set import ScenarioSet
from arnp_pyro.data.schema import (
    DT,
    LANE_WIDTH,
    SchemaError,
    block_bounds,
    scenario_row,
)

from ..smoothing import KalmanNoise
from .commonroad_roads import (
    RoadFrame,
    Subnetwork,
    carriageways,
    ending_lanelets,
    lane_numbers,
    reference_line,
)
from .commonroad_tracks import (
    ORIENTATION_TOLERANCE_DEG,
    check_velocities,
    merge_samples,
    obstacle_samples,
    orientation_offset,
    owners,
    road_table,
    road_velocities,
    time_step_from_motion,
    tracks_on_map,
)
from .ngsim import MAIN_LANES, event_tracks, rows_by_frame
from .pieces import track_pieces

__all__ = [
    "CommonRoadReport",
    "Recording",
    "read_commonroad",
    "read_recording",
    "scenario_set_of",
    "read_commonroad_file",
    "is_commonroad_file",
    "commonroad_files",
    "check_blocks",
    "recorded_motion",
    "estimate_kalman_noise",
    "KALMAN_NOISE",
    "BLOCK_S",
    "GAP_S",
]

_INSTALL = (
    "the CommonRoad reader needs commonroad-io: pip install 'arnp-pyro[commonroad]' "
    "(or pip install commonroad-io)"
)


#: the causal filter's noise (lateral, longitudinal) when a read smooths and is given none:
#: fitted by maximum likelihood to 400 tracks of MONA's 46 files at 5 Hz (seed 0,
#: :func:`estimate_kalman_noise`; docs/data.md). Lateral positions are near exact and lateral
#: velocities noisy; longitudinal speeds exact (the fit's lower bound) and positions not.
KALMAN_NOISE = (KalmanNoise(q=0.133, r_p=0.00401, r_v=0.125),
                KalmanNoise(q=0.565, r_p=0.245, r_v=0.001))  # fmt: skip


#: split blocks of a stitched recording and the gap between them, s (docs/data.md: chosen by
#: measuring what each keeps on MONA)
BLOCK_S = 96.0


GAP_S = 8.0


def _reader():
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError(_INSTALL) from e
    return CommonRoadFileReader


def is_commonroad_file(path) -> bool:
    """True for an XML file whose root element is ``commonRoad``."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() != ".xml":
        return False
    with open(p, "rb") as fh:
        head = fh.read(4096)
    return b"<commonRoad" in head


def commonroad_files(path) -> list[Path]:
    """The CommonRoad XML files of a file or a folder and its subfolders (sorted), or a clear
    error."""
    p = Path(path)
    if not p.exists():
        raise SchemaError(f"{p}: no such file or folder")
    files = sorted(f for f in p.rglob("*.xml") if is_commonroad_file(f)) if p.is_dir() else [p]
    if not files:
        raise SchemaError(f"{p}: no CommonRoad XML file (root element <commonRoad>) in it")
    for f in files:
        if not is_commonroad_file(f):
            raise SchemaError(f"{f}: not a CommonRoad XML file (no <commonRoad> root element)")
    return files


@dataclass
class CommonRoadReport:
    """What a read kept and skipped, and why (summed over files)."""

    files: int = 0
    vehicles: int = 0
    vehicles_off_lanes: int = 0
    pieces_too_short: int = 0
    lane_changes_found: int = 0
    lane_changes_kept: int = 0
    lane_changes_auxiliary: int = 0
    merges: int = 0  # changes out of a lane that ends (an acceleration lane, a dropped lane)
    skipped_unstable: int = 0
    skipped_not_adjacent: int = 0
    keeps: int = 0
    stitched_windows: int = 0  # files joined into longer recordings
    # recordings whose orientations were turned to the direction of motion (deg)
    orientation_offsets_deg: dict = field(default_factory=dict)
    # split blocks of stitched recordings (:func:`read_commonroad`)
    trimmed_to_block: int = 0  # scenarios whose ego track was cut to its block, less the gap
    dropped_at_blocks: int = 0  # ... and then too short, or its crossing in the gap: left out
    lane_changes_dropped_at_blocks: int = 0
    vehicles_in_two_splits: int = 0  # in any role, before the scenarios sharing them went
    dropped_shared_vehicle: int = 0  # scenarios left out: a vehicle of theirs is in another split
    lane_changes_dropped_shared_vehicle: int = 0
    velocity_check: dict = field(default_factory=dict)
    lanes: dict = field(default_factory=dict)
    # recordings whose declared time step the motion contradicts: [declared, used] (s)
    time_steps_corrected: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _open(path: Path):
    """The ``Scenario`` of a CommonRoad file, its time step checked."""
    Reader = _reader()
    try:
        # commonroad-io logs a warning per deprecated successor tag (MONA's files): kept quiet
        log = logging.getLogger("commonroad")
        level = log.level
        log.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                scenario, _ = Reader(str(path)).open()
        finally:
            log.setLevel(level)
    except Exception as e:
        raise SchemaError(
            f"{path}: not a readable CommonRoad file ({type(e).__name__}: {e})"
        ) from e
    dt = float(getattr(scenario, "dt", DT) or 0.0)
    if not (0.0 < dt <= 1.0):
        raise SchemaError(f'{path}: <commonRoad timeStepSize="{dt}">: expected 0 < step <= 1 s')
    return scenario


@dataclass
class _Road:
    """One carriageway: its lanes, numbered from its own left, and its road frame."""

    number: dict  # lanelet id -> lane number
    kinds: dict  # "main", "auxiliary", "ramp" -> lane numbers
    frame: RoadFrame
    site: str
    width: float  # median width of the main lanes, m
    name: str = ""  # "" for the main carriageway, "-opposite" for the other
    ending: frozenset = frozenset()  # lanelets of lanes that end beside a lane going on


@dataclass
class Recording:
    """What a reader hands the track pipeline: a lanelet network (``commonroad-io``'s, or one
    built from another map format), every vehicle's recorded states (``samples``, as
    :func:`obstacle_samples` gives them: ``t`` s, ``px, py`` centres, ``theta``, ``v``, ``acc``,
    ``length``, ``width``, ``shift``), the recording period ``dt`` and its names."""

    network: object
    samples: dict
    dt: float
    bench: str  # scenario names' stem
    map_id: str  # the split's group for files read alone
    file: str  # the file (or files) it came from, for the scenario rows
    where: str  # how errors name it
    site: str = "default"
    stitched: bool = False  # windows of one recording joined: split into time blocks
    n_files: int = 1


def _site(bench: str) -> str:
    bench = bench.upper()
    return "us101" if "US101" in bench else "i80" if "I80" in bench else "default"


def _road(net, site: str, main_lanes, where: str) -> list[_Road]:
    """The carriageways of a lanelet network (:func:`carriageways`), the main one first."""
    # NGSIM's sites number their main lanes; anywhere else every parallel lane is a main one
    lanes_main = main_lanes or (MAIN_LANES.get(site) if site in ("us101", "i80") else None)
    if not net.lanelets:
        raise SchemaError(f"{where}: the lanelet network is empty (no <lanelet> element)")
    roads = []
    for i, ids in enumerate(carriageways(net)):
        sub = Subnetwork(net, ids)
        try:
            number, kinds = lane_numbers(sub, lanes_main)
        except SchemaError as e:
            raise SchemaError(f"{where}: {e}") from None
        widths = [
            float(np.median(np.linalg.norm(ll.left_vertices - ll.right_vertices, axis=1)))
            for ll in sub.lanelets
            if number[ll.lanelet_id] in kinds["main"]
        ]
        width = float(np.median(widths)) if widths else LANE_WIDTH
        frame = RoadFrame(reference_line(sub, number))
        roads.append(_Road(number, kinds, frame, site, width, "" if i == 0 else "-opposite",
                           ending_lanelets(sub)))  # fmt: skip
    return roads


def _file_scenarios(tab, road: _Road, meta: dict, stay, min_len, max_range, report):
    """Tracks and scenario rows of every usable piece of every vehicle of one file."""
    rec = {
        c: tab[k].to_numpy(np.int64)
        for c, k in (("vid", "vid"), ("frame", "frame"), ("lane", "lane"))
    }
    vals = tab[["x", "y", "vx", "vy", "ax", "ay", "length", "width"]].to_numpy(np.float64)
    ending = tab["ending"].to_numpy(bool)
    ok = np.ones(len(tab), bool)
    by_frame = rows_by_frame(rec["frame"])
    aux = set(road.kinds["auxiliary"])
    driving = list(set(road.kinds["main"]) | aux)
    new_run = (rec["vid"][1:] != rec["vid"][:-1]) | (np.diff(rec["frame"]) != 1)
    starts = np.flatnonzero(np.r_[True, new_run])
    stops = np.r_[starts[1:], len(tab)]
    tracks, rows = [], []
    for a, b in zip(starts, stops, strict=True):
        on = np.isin(rec["lane"][a:b], driving)
        for piece in track_pieces(rec["lane"][a:b], on, stay, min_len, report):
            piece = _in_block(piece, int(rec["frame"][a]), meta, min_len, report)
            if piece is None:
                continue
            lo, hi, k, kind, la, lb, block = piece
            v, ref = int(rec["vid"][a]), int(rec["frame"][a + k])
            name = f"cr-{meta['bench']}-{v}-{ref}" + ("-keep" if kind == "keep" else "")
            near = np.arange(min(la, lb) - 1, max(la, lb) + 2)
            ego_rows = np.arange(a + lo, a + hi)
            tracks.append(
                event_tracks(rec, vals, ok, by_frame, ego_rows, near, name, ref, max_range)
            )
            merge = kind != "keep" and bool(ending[a + k - 1])  # out of a lane that ends
            if kind == "keep":
                report.keeps += 1
            else:
                report.lane_changes_kept += 1
                report.lane_changes_auxiliary += int(la in aux or lb in aux)
                report.merges += int(merge)
            rows.append(
                scenario_row(
                    name,
                    kind,
                    "commonroad",
                    road.site,
                    origin_lane=la,
                    target_lane=lb,
                    lane_x0=0.0,
                    lane_width=road.width,
                    n_lanes=len(road.kinds["main"]),
                    recording=meta["file"],
                    map=meta["map"],
                    block=block,
                    ego_vehicle_id=v,
                    reference_frame_id=ref,
                    merge=merge,
                )
            )
    return tracks, rows


def _in_block(piece, frame0: int, meta: dict, min_len: int, report: CommonRoadReport):
    """A piece of a track (:func:`~.pieces.track_pieces`, rows from the run's first frame
    ``frame0``) with its split block: its map, or in a stitched recording the block of
    ``block_frames`` frames holding its reference frame, the piece cut to that block less half
    the gap at each edge that borders another block (not at the recording's ends). None,
    counted, when what is left is shorter than ``min_len`` frames or no longer holds its
    crossing."""
    lo, hi, k, kind, la, lb = piece
    size = meta.get("block_frames")
    if not size:
        return lo, hi, k, kind, la, lb, meta["map"]
    b, start, stop = block_bounds(frame0 + k, size, meta["gap_frames"], meta["first_frame"],
                                  meta["last_frame"])  # fmt: skip
    lo2, hi2 = max(lo, start - frame0), min(hi, stop - frame0)
    if (lo2, hi2) != (lo, hi):
        report.trimmed_to_block += 1
        if kind == "keep":
            k = lo2 + (hi2 - lo2) // 2
        if hi2 - lo2 < min_len or not lo2 <= k < hi2:
            report.dropped_at_blocks += 1
            report.lane_changes_dropped_at_blocks += int(kind != "keep")
            return None
    return lo2, hi2, k, kind, la, lb, f"{meta['map']}-b{b}"


def _window(scenario, steps: tuple[int, int]) -> tuple[int, int, str] | None:
    """Where a file that is one window of a longer recording sits on the recording's clock:
    ``(first step, offset to add to its own steps, recording key)``, or None for any other file.
    ``steps``: its first and last time steps (:func:`_steps`). Two namings are read:

    * MONA's: a benchmark id ending ``_<first>_T-<last>`` whose own steps ``0..n-1`` end at
      ``last`` (``C-DEU_MONAWest-2_80_T-159``): offset ``first``;
    * ``commonroad-dataset-converter``'s: ``_<recording><first>_T-<last>`` (the recording's id
      and the window's first frame written as one number, ``DEU_Merging-1_3201_T-400``) whose
      steps are the recording's frames ``first..last``: offset 0, the recording ``3``.
    """
    m = re.search(r"_(\d+)_T-(\d+)$", str(scenario.scenario_id))
    if not m or not scenario.dynamic_obstacles:
        return None
    head, last = m.group(1), int(m.group(2))
    lo, hi = steps
    if hi == last and lo > 0 and head.endswith(str(lo)):
        return lo, 0, head[: -len(str(lo))]
    if int(head) < last and abs(last - hi - int(head)) <= 1:
        return last - hi, last - hi, ""
    return None


def _map_id(scenario) -> str:
    sid = scenario.scenario_id
    return f"{sid.country_id}_{sid.map_name}-{sid.map_id}"


def _from_files(items, report: CommonRoadReport | None = None) -> Recording:
    """A recording of CommonRoad files: one file, or consecutive windows of one map (``items``:
    (path, scenario, first step)), their vehicles' states merged by id; a time step that the
    motion contradicts (:func:`time_step_from_motion`) replaced, and reported."""
    path0, sc0, _ = items[0]
    where = str(path0) if len(items) == 1 else f"{path0} .. {items[-1][0].name}"
    samples = merge_samples([obstacle_samples(sc, str(p), off) for p, sc, off in items])
    name = path0.name if len(items) == 1 else f"{path0.name}..{items[-1][0].name}"
    sid, dt = str(sc0.scenario_id), float(sc0.dt)
    step = time_step_from_motion(samples, dt)
    if step is not None:  # the declared step contradicts the motion: the motion's
        for r in samples.values():
            r["t"] = r["t"] * (step / dt)
        if report is not None:
            report.time_steps_corrected[sid] = [dt, step]
        dt = step
    return Recording(sc0.lanelet_network, samples, dt, sid, _map_id(sc0), name, where,
                     _site(sid), len(items) > 1, len(items))  # fmt: skip


def _recording_on_map(rec: Recording, main_lanes, report: CommonRoadReport | None = None):
    """A recording's roads (:func:`_road`), its vehicles' states (orientations turned to the
    motion where they are off it, :func:`orientation_offset`), their tracks on the map
    (:func:`tracks_on_map`), and each track's road and lanes (:func:`owners`)."""
    roads = _road(rec.network, rec.site, main_lanes, rec.where)
    samples = rec.samples
    offset = orientation_offset(samples)
    if abs(offset) > np.radians(ORIENTATION_TOLERANCE_DEG):  # orientations turned to the motion
        for r in samples.values():
            r["theta"] = r["theta"] + offset
        if report is not None:
            report.orientation_offsets_deg[rec.bench] = round(float(np.degrees(offset)), 3)
    tracks = tracks_on_map(samples, rec.network, rec.dt)
    owner, lanes = owners(tracks, roads)
    return roads, samples, tracks, owner, lanes


def read_recording(rec: Recording, main_lanes, min_track_s, min_stay_s, max_range, blocks,
                   report, smooth=None):  # fmt: skip
    """Tracks, scenario rows and velocity checks of one recording (:class:`Recording`);
    ``blocks``: the split blocks' length and gap (s) of a stitched recording; ``smooth``: the
    lateral and longitudinal :class:`~arnp_pyro.data.smoothing.KalmanNoise` of the causal
    filter, or None (the recorded states)."""
    roads, samples, tracks_map, owner, lanes = _recording_on_map(rec, main_lanes, report)
    report.files += rec.n_files
    report.vehicles += len(samples)
    if rec.n_files > 1:
        report.stitched_windows += rec.n_files
    stay = int(round(min_stay_s / DT))
    min_len = int(round(min_track_s / DT)) + 1
    tracks, rows, checks = [], [], []
    for i, road in enumerate(roads):
        tab = road_table(tracks_map, road, owner, lanes, i, smooth, rec.dt)
        if not len(tab):
            continue
        meta = {
            "bench": f"{rec.bench}{road.name}",
            "file": rec.file,
            "map": rec.map_id + road.name,
            "block_frames": int(round(blocks[0] / DT)) if rec.stitched else None,
            "gap_frames": int(round(blocks[1] / DT)),
            "first_frame": int(min(t["frame"][0] for t in tracks_map)),
            "last_frame": int(max(t["frame"][-1] for t in tracks_map)),
        }
        report.lanes[meta["bench"]] = road.kinds
        tr, ro = _file_scenarios(tab, road, meta, stay, min_len, max_range, report)
        tracks += tr
        rows += ro
        checks.append(check_velocities(tab))
    return tracks, rows, checks


def read_commonroad_file(
    path: str | os.PathLike,
    main_lanes: tuple[int, ...] | None = None,
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    report: CommonRoadReport | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Tracks, scenario rows and the velocity check of one CommonRoad file (no split, no
    stitching)."""
    path = Path(path)
    report = report if report is not None else CommonRoadReport()
    rec = _from_files([(path, _open(path), 0)], report)
    tracks, rows, checks = read_recording(
        rec, main_lanes, min_track_s, min_stay_s, max_range, (0.0, 0.0), report
    )
    return (
        pd.concat(tracks, ignore_index=True) if tracks else pd.DataFrame(),
        pd.DataFrame(rows),
        _sum_checks(checks),
    )


def _recordings(files: list[Path], stitch: bool, progress: bool) -> list[list]:
    """The files opened and grouped into recordings: runs of consecutive windows of one map
    and lanelet network (:func:`_window`) when ``stitch``, every other file alone."""
    from tqdm.auto import tqdm

    alone, windows = [], {}
    for f in tqdm(files, disable=not progress, desc="commonroad files"):
        sc = _open(f)
        steps = _steps(sc) if stitch and sc.dynamic_obstacles else (0, -1)
        where = _window(sc, steps) if stitch else None
        if where is None:
            alone.append([(f, sc, 0)])
            continue
        first, offset, recording = where
        net = tuple(sorted(ll.lanelet_id for ll in sc.lanelet_network.lanelets))
        key = (_map_id(sc), recording, net, float(sc.dt))
        windows.setdefault(key, []).append((f, sc, offset, first, steps[1] - steps[0] + 1))
    out = []
    for items in windows.values():
        items.sort(key=lambda it: it[3])
        run = [items[0]]
        for it in items[1:]:
            if it[3] == run[-1][3] + run[-1][4]:  # starts on the frame after the last one's end
                run.append(it)
            else:
                out.append(run)
                run = [it]
        out.append(run)
    return alone + [[it[:3] for it in run] for run in out]


def _steps(scenario) -> tuple[int, int]:
    """The first and last time steps of a file's states."""
    lo, hi = None, 0
    for ob in scenario.dynamic_obstacles:
        traj = getattr(getattr(ob, "prediction", None), "trajectory", None)
        states = [ob.initial_state, *(traj.state_list if traj is not None else [])]
        ts = [int(st.time_step) for st in states]
        lo, hi = min(ts) if lo is None else min(lo, *ts), max(hi, *ts)
    return (lo or 0), hi


def _sum_checks(checks: list[dict]) -> dict:
    """The velocity checks of several tables as one (weighted by their frame pairs)."""
    n = sum(c["pairs"] for c in checks)
    out = {
        k: float(np.sqrt(sum(c[k] ** 2 * c["pairs"] for c in checks) / max(n, 1)))
        for k in ("rms_vx", "rms_vy")
    }
    out.update(
        {
            k: float(sum(c[k] * c["pairs"] for c in checks) / max(n, 1))
            for k in ("mean_vx", "mean_vy")
        }
    )
    out["pairs"] = n
    return out


def read_commonroad(
    path: str | os.PathLike,
    main_lanes: tuple[int, ...] | None = None,
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    split_seed: int | None = 0,
    split_fractions=(0.6, 0.2, 0.2),
    progress: bool = False,
    stitch: bool = True,
    block_s: float = BLOCK_S,
    gap_s: float = GAP_S,
    smooth: bool = False,
    kalman_noise: tuple | None = None,
) -> tuple[ScenarioSet, CommonRoadReport]:
    """Read a CommonRoad file or a folder of them into one scenario set (schema version 2).

    Any ``timeStepSize`` is read, resampled causally to the project's 0.1 s frames
    (:func:`resample_causal`). With ``stitch``, consecutive windows of one recording (MONA's
    16 s files) are joined by vehicle id, so tracks run across them, and the recording's clock
    is cut into split blocks of ``block_s`` seconds: a scenario belongs to the block of its
    reference frame (the crossing; a keep's middle) and its ego track is cut to that block, less
    ``gap_s / 2`` at each edge that borders another block, so that scenarios of two blocks are
    at least ``gap_s`` apart (too short then: left out, counted). ``split_seed`` assigns
    train/val/test per block (a map, for files read alone), stratified by lane changes, and
    then every scenario holding a vehicle (in any role) that also appears in a scenario of
    another split is left out, the vehicle staying in the split where it is an ego most often,
    else where it appears most (:func:`~arnp_pyro.data.schema.keep_vehicles_apart`); ``None``:
    no split, nothing left out. With ``smooth``, every track's positions, velocities and
    accelerations are those of a causal Kalman filter of its recorded states
    (:mod:`arnp_pyro.data.smoothing`; lanes, scenarios and splits are the same), its noise
    ``kalman_noise`` (lateral, longitudinal
    :class:`~arnp_pyro.data.smoothing.KalmanNoise`), by default :data:`KALMAN_NOISE`.
    Returns the set and a :class:`CommonRoadReport`.
    """
    check_blocks(block_s, gap_s)
    files = commonroad_files(path)
    report = CommonRoadReport()
    tracks, rows, checks = [], [], []
    noise = (kalman_noise or KALMAN_NOISE) if smooth else None
    for items in _recordings(files, stitch, progress):
        tr, ro, ch = read_recording(
            _from_files(items, report),
            main_lanes,
            min_track_s,
            min_stay_s,
            max_range,
            (block_s, gap_s),
            report,
            noise,
        )
        tracks += tr
        rows += ro
        checks += ch
    settings = {"min_track_s": min_track_s, "min_stay_s": min_stay_s, "max_range": max_range,
                "stitch": stitch, "block_s": block_s, "gap_s": gap_s,
                "kalman_noise": [n.as_dict() for n in noise] if noise else None}  # fmt: skip
    frame = _FRAME + ("; causal Kalman filter of the recorded states" if smooth else "")
    meta = {"reader": "commonroad", "file": str(path), "road_frame": frame, "settings": settings}
    return scenario_set_of(path, tracks, rows, checks, report, meta, split_seed, split_fractions)


_FRAME = ("curvilinear along lane 1's left bound of each carriageway (0.5 m resampling, 2 m "
          "Gaussian smoothing); x right of it, y arc length; front centres; frames resampled "
          "causally to 0.1 s")  # fmt: skip


def scenario_set_of(path, tracks, rows, checks, report, meta, split_seed, split_fractions):
    """The scenario set of what :func:`read_recording` gave for every recording of ``path``:
    its velocity check summed, split by block with vehicles kept apart (``split_seed`` None: no
    split), the report in its meta; a clear error when nothing was kept."""
    if not rows:
        raise SchemaError(
            f"{path}: no vehicle with a usable piece of at least "
            f"{meta['settings']['min_track_s']} s on the lanes (vehicles {report.vehicles}, "
            f"off the lanes {report.vehicles_off_lanes}, too short {report.pieces_too_short}, "
            f"unstable changes {report.skipped_unstable})"
        )
    report.velocity_check = _sum_checks(checks)
    sset = ScenarioSet(pd.concat(tracks, ignore_index=True), pd.DataFrame(rows), meta, str(path))
    if split_seed is not None:
        sset = sset.with_split(split_fractions, seed=split_seed, group="block", stratify=True)
        apart = sset.meta["vehicles_apart"]
        report.vehicles_in_two_splits = apart["vehicles_in_two_splits"]
        report.dropped_shared_vehicle = apart["scenarios_left_out"]
        report.lane_changes_dropped_shared_vehicle = apart["lane_changes_left_out"]
    sset.meta["report"] = report.as_dict()
    return sset, report


def check_blocks(block_s: float, gap_s: float) -> None:
    """ValueError unless ``block_s >= 0`` and ``0 <= gap_s < block_s / 2`` (``block_s`` 0: one
    block per map, no gap)."""
    if block_s < 0 or gap_s < 0 or (block_s > 0 and gap_s >= block_s / 2):
        raise ValueError(f"gap_s={gap_s} must be >= 0 and under half of block_s={block_s}")


def recorded_motion(path: str | os.PathLike, main_lanes=None) -> tuple[list, list, float]:
    """Every track's road-frame measurements at its recorded instants, lateral ``[n, 2]``
    (``x``, ``vx``) and longitudinal (``y``, ``vy``), and the recording period (s): what
    :func:`estimate_kalman_noise` fits. Windows of a recording are stitched."""
    lat, lon, dts = [], [], set()
    for items in _recordings(commonroad_files(path), True, False):
        roads, _, tracks, owner, _ = _recording_on_map(_from_files(items), main_lanes)
        dts.add(round(float(items[0][1].dt), 9))
        for tr, own in zip(tracks, owner, strict=True):
            if len(tr["rec"]["t"]) < 10:
                continue
            x, y, vx, vy, _ = road_velocities(
                roads[own], tr["rec"]["front"], tr["rec"]["theta"], tr["rec"]["v"]
            )
            lat.append(np.stack([x, vx], -1))
            lon.append(np.stack([y, vy], -1))
    if len(dts) != 1:
        raise SchemaError(f"{path}: recordings of several time steps {sorted(dts)}; fit each")
    return lat, lon, dts.pop()


def estimate_kalman_noise(path: str | os.PathLike, max_tracks: int = 400, seed: int = 0):
    """The causal filter's noise (lateral, longitudinal :class:`KalmanNoise`) fitted by maximum
    likelihood (:func:`arnp_pyro.data.smoothing.fit_noise`) to up to ``max_tracks`` tracks of
    the CommonRoad files at ``path``, drawn with ``seed``."""
    from ..smoothing import fit_noise

    lat, lon, dt = recorded_motion(path)
    pick = np.random.default_rng(seed).permutation(len(lat))[:max_tracks]
    return (fit_noise([lat[i] for i in pick], dt), fit_noise([lon[i] for i in pick], dt))
