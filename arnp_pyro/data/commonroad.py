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

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from .ngsim import MAIN_LANES, _event_tracks, rows_by_frame
from .schema import DT, LANE_WIDTH, ScenarioSet, SchemaError, causal_diff, scenario_row

__all__ = [
    "CommonRoadReport",
    "RoadFrame",
    "lane_numbers",
    "read_commonroad",
    "read_commonroad_file",
    "is_commonroad_file",
    "commonroad_files",
]

_INSTALL = (
    "the CommonRoad reader needs commonroad-io: pip install 'arnp-pyro[commonroad]' "
    "(or pip install commonroad-io)"
)
#: resampling step and smoothing scale of the reference line, m
_REF_STEP = 0.5
_REF_SMOOTH = 2.0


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
    """The CommonRoad XML files of a file or a folder (sorted), or a clear error."""
    p = Path(path)
    if not p.exists():
        raise SchemaError(f"{p}: no such file or folder")
    files = sorted(f for f in p.glob("*.xml") if is_commonroad_file(f)) if p.is_dir() else [p]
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
    skipped_unstable: int = 0
    skipped_not_adjacent: int = 0
    keeps: int = 0
    velocity_check: dict = field(default_factory=dict)
    lanes: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


# --------------------------------------------------------------------------- lanes


def lane_numbers(network, main_lanes=None) -> tuple[dict[int, int], dict[str, list[int]]]:
    """Lane number of every lanelet (1 = leftmost) and the lanes by kind.

    Returns ``(number_of, kinds)`` with ``kinds = {"main": [...], "auxiliary": [...],
    "ramp": [...]}``.
    """
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}
    if not lanelets:
        raise SchemaError("the lanelet network is empty (no <lanelet> element)")

    def same(ll, side):
        adj = getattr(ll, f"adj_{side}")
        return (
            adj is not None and bool(getattr(ll, f"adj_{side}_same_direction")) and adj in lanelets
        )

    number = {}
    for lid, ll in lanelets.items():
        n, cur, seen = 1, ll, {lid}
        while same(cur, "left"):
            cur = lanelets[cur.adj_left]
            if cur.lanelet_id in seen:
                raise SchemaError(f"lanelet id={lid}: its adjacentLeft links form a cycle")
            seen.add(cur.lanelet_id)
            n += 1
        number[lid] = n
    parallel = any(same(ll, "right") for ll in lanelets.values())
    isolated = [
        lid for lid, ll in lanelets.items() if not same(ll, "left") and not same(ll, "right")
    ]
    n_lanes = max(number.values())
    ramp = n_lanes + 1
    if parallel:
        for lid in isolated:
            number[lid] = ramp
    lanes = sorted(set(v for k, v in number.items() if not (parallel and k in isolated)))
    main = [ln for ln in lanes if main_lanes is None or ln in main_lanes]
    kinds = {
        "main": main,
        "auxiliary": [ln for ln in lanes if ln not in main],
        "ramp": [ramp] if parallel and isolated else [],
    }
    return number, kinds


# --------------------------------------------------------------------------- road frame


class RoadFrame:
    """A curvilinear frame along a polyline: ``(x lateral, right-positive; y arc length)``."""

    def __init__(self, polyline: np.ndarray, step: float = _REF_STEP, smooth: float = _REF_SMOOTH):
        p = np.asarray(polyline, np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-6]
        p = p[keep]
        if len(p) < 2:
            raise SchemaError("the reference line (lane 1's left bound) has fewer than 2 points")
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        n = max(2, int(np.ceil(s[-1] / step)) + 1)
        si = np.linspace(0.0, s[-1], n)
        q = np.stack([np.interp(si, s, p[:, 0]), np.interp(si, s, p[:, 1])], -1)
        if smooth > 0 and n > 4:
            q = gaussian_filter1d(q, smooth / (si[1] - si[0]), axis=0, mode="nearest")
            q[0], q[-1] = p[0], p[-1]
        d = np.diff(q, axis=0)
        ln = np.linalg.norm(d, axis=1)
        self.points = q[:-1]  # [K, 2] segment starts
        self.tangent = d / ln[:, None]  # [K, 2]
        self.length = ln  # [K]
        self.s0 = np.r_[0.0, np.cumsum(ln)[:-1]]  # [K]
        heading = np.unwrap(np.arctan2(self.tangent[:, 1], self.tangent[:, 0]))
        self.heading = heading  # [K]
        mid = self.s0 + ln / 2
        self.mid = mid  # [K] arc length of each segment's middle
        kappa = np.gradient(heading, mid) if len(mid) > 1 else np.zeros(1)
        self.kappa = gaussian_filter1d(kappa, smooth / step) if len(kappa) > 4 else kappa

    def heading_at(self, y: np.ndarray) -> np.ndarray:
        """Heading of the line (rad, map frame) at arc lengths ``y``, linear between segments."""
        return np.interp(y, self.mid, self.heading)

    def curvature_at(self, y: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, > 0 bending left) at arc lengths ``y``."""
        return np.interp(y, self.mid, self.kappa)

    def project(self, xy: np.ndarray, chunk: int = 4096):
        """Road coordinates of map points ``xy [N, 2]``: ``(x [N], y [N], segment [N])``."""
        xy = np.asarray(xy, np.float64)
        K = len(self.length)
        xs, ys, ks = [], [], []
        for a in range(0, len(xy), chunk):
            pt = xy[a : a + chunk]
            rel = pt[:, None, :] - self.points[None]  # [n, K, 2]
            u = np.einsum("nkc,kc->nk", rel, self.tangent)  # along each segment
            lo = np.where(np.arange(K) == 0, -np.inf, 0.0)  # ends extended straight
            hi = np.where(np.arange(K) == K - 1, np.inf, self.length)
            uc = np.clip(u, lo, hi)
            foot = self.points[None] + uc[..., None] * self.tangent[None]
            dist = np.linalg.norm(pt[:, None, :] - foot, axis=-1)  # [n, K]
            k = np.argmin(dist, axis=1)
            r = np.arange(len(pt))
            t = self.tangent[k]
            rk = rel[r, k]
            cross = t[:, 0] * rk[:, 1] - t[:, 1] * rk[:, 0]  # > 0: left of the line
            xs.append(-cross)
            ys.append(self.s0[k] + uc[r, k])
            ks.append(k)
        if not xs:
            return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
        return np.concatenate(xs), np.concatenate(ys), np.concatenate(ks)


def _reference_line(network, number: dict[int, int]) -> np.ndarray:
    """Lane 1's left bound along its longest successor chain, [K, 2]."""
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}
    lane1 = {lid for lid, n in number.items() if n == 1}
    starts = [lid for lid in lane1 if not (set(lanelets[lid].predecessor) & lane1)] or sorted(lane1)
    best, best_len = None, -1.0
    for st in sorted(starts):
        chain, cur = [st], st
        while True:
            nxt = [s for s in lanelets[cur].successor if s in lane1 and s not in chain]
            if not nxt:
                break
            cur = nxt[0]
            chain.append(cur)
        pts = np.concatenate([lanelets[c].left_vertices for c in chain])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        if length > best_len:
            best, best_len = pts, length
    return best


# --------------------------------------------------------------------------- vehicles


def _states(obstacle, where: str) -> dict[str, np.ndarray]:
    """Time steps and recorded states of one obstacle, checked."""
    el = f"{where}: dynamicObstacle id={obstacle.obstacle_id}"
    pred = getattr(obstacle, "prediction", None)
    traj = getattr(pred, "trajectory", None)
    states = [obstacle.initial_state] + (list(traj.state_list) if traj is not None else [])
    out = {k: [] for k in ("step", "px", "py", "theta", "v", "acc")}
    for st in states:
        ts = getattr(st, "time_step", None)
        pos = getattr(st, "position", None)
        theta = getattr(st, "orientation", None)
        v = getattr(st, "velocity", None)
        vy_map = getattr(st, "velocity_y", None)
        if theta is None and v is not None and vy_map is not None:  # point-mass states
            theta, v = float(np.arctan2(vy_map, v)), float(np.hypot(v, vy_map))
        if ts is None or pos is None or theta is None or v is None:
            missing = [
                n
                for n, val in (
                    ("time", ts),
                    ("position", pos),
                    ("orientation", theta),
                    ("velocity", v),
                )
                if val is None
            ]
            raise SchemaError(f"{el}: a state at time step {ts} has no {', '.join(missing)}")
        pos = np.asarray(pos, np.float64).reshape(-1)
        if pos.shape != (2,):
            raise SchemaError(f"{el} time step {ts}: position is not a point (a shape?)")
        acc = getattr(st, "acceleration", None)
        vals = (float(pos[0]), float(pos[1]), float(theta), float(v), float(acc or 0.0))
        if not np.isfinite(vals).all():
            raise SchemaError(
                f"{el} time step {ts}: a non-finite position, orientation or velocity"
            )
        out["step"].append(int(ts))
        for k, val in zip(("px", "py", "theta", "v", "acc"), vals, strict=True):
            out[k].append(val)
    rec = {k: np.asarray(v) for k, v in out.items()}
    if (np.diff(rec["step"]) != 1).any():
        bad = int(np.flatnonzero(np.diff(rec["step"]) != 1)[0])
        raise SchemaError(
            f"{el}: time steps are not consecutive ({rec['step'][bad]} then {rec['step'][bad + 1]})"
        )
    shape = obstacle.obstacle_shape
    length, width = getattr(shape, "length", None), getattr(shape, "width", None)
    if length is None or width is None or not (0 < length < 100 and 0 < width < 20):
        raise SchemaError(f"{el}: shape needs a rectangle with length and width (got {shape})")
    rec["shift"] = float(getattr(shape, "origin_x_shift", 0.0) or 0.0)
    rec["length"] = np.full(len(rec["step"]), float(length))
    rec["width"] = np.full(len(rec["step"]), float(width))
    return rec


def _vehicle_table(scenario, frame: RoadFrame, number: dict[int, int], where: str) -> pd.DataFrame:
    """One row per (vehicle, frame): road-frame front-centre states and lane."""
    parts = []
    for ob in sorted(scenario.dynamic_obstacles, key=lambda o: o.obstacle_id):
        r = _states(ob, where)
        c, s_ = np.cos(r["theta"]), np.sin(r["theta"])
        ahead = r["length"] / 2 - r["shift"]  # from the state's position to the front centre
        front = np.stack([r["px"] + ahead * c, r["py"] + ahead * s_], -1)
        x, y, _ = frame.project(front)
        psi, kappa = frame.heading_at(y), frame.curvature_at(y)
        dpsi = np.angle(np.exp(1j * (r["theta"] - psi)))
        vx = r["v"] * np.sin(-dpsi)
        vy = r["v"] * np.cos(dpsi) / np.clip(1.0 + kappa * x, 0.5, 2.0)
        hits = scenario.lanelet_network.find_lanelet_by_position(list(front))
        lane = np.array([min((number[h] for h in hs if h in number), default=-1) for hs in hits])
        parts.append(
            pd.DataFrame(
                {
                    "vid": ob.obstacle_id,
                    "frame": r["step"],
                    "x": x,
                    "y": y,
                    "vx": vx,
                    "vy": vy,
                    "ax": causal_diff(vx),
                    "ay": r["acc"] * np.cos(dpsi),
                    "length": r["length"],
                    "width": r["width"],
                    "lane": lane,
                }
            )
        )
    if not parts:
        raise SchemaError(f"{where}: no dynamicObstacle (no vehicle) in the file")
    return pd.concat(parts, ignore_index=True)


def _velocity_check(tab: pd.DataFrame) -> dict:
    """RMS of recorded minus backward-difference velocities (m/s), lateral and longitudinal."""
    same = (tab["vid"].to_numpy()[1:] == tab["vid"].to_numpy()[:-1]) & (
        np.diff(tab["frame"].to_numpy()) == 1
    )
    out = {}
    for c, v in (("x", "vx"), ("y", "vy")):
        fd = np.diff(tab[c].to_numpy()) / DT
        avg = (tab[v].to_numpy()[1:] + tab[v].to_numpy()[:-1]) / 2
        err = (avg - fd)[same]
        out[f"rms_{v}"] = float(np.sqrt(np.mean(err**2))) if len(err) else float("nan")
        out[f"mean_{v}"] = float(np.mean(err)) if len(err) else float("nan")
    out["pairs"] = int(same.sum())
    return out


# --------------------------------------------------------------------------- scenarios


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _lane_runs(ln: np.ndarray) -> list[tuple[int, int, int]]:
    """``(lane, start, stop)`` of each run of one lane number."""
    edge = np.flatnonzero(np.r_[True, ln[1:] != ln[:-1], True])
    return [(int(ln[edge[i]]), int(edge[i]), int(edge[i + 1])) for i in range(len(edge) - 1)]


def _changes(ln: np.ndarray, stay: int, report: CommonRoadReport) -> list[tuple[int, int, int]]:
    """``(k, la, lb)`` of each lane change held ``stay`` frames on both sides.

    The lane sequence is read through its *stable* runs (at least ``stay`` frames): a front
    centre that wavers on a marking (2, 3, 2, 3, 3, ...) makes one change, at the first frame
    on the new lane after the last frame of the old lane's stable run. A change whose old or new
    lane is held less than ``stay`` frames at the track's edge is counted as unstable.
    """
    runs = _lane_runs(ln)
    stable = [r for r in runs if r[2] - r[1] >= stay]
    out = []
    for (la, _, stop_a), (lb, start_b, _) in zip(stable[:-1], stable[1:], strict=True):
        if la == lb:
            continue  # a wavering that returned to the same lane: no change
        report.lane_changes_found += 1
        if abs(la - lb) != 1:
            report.skipped_not_adjacent += 1
            continue
        k = stop_a + int(np.flatnonzero(ln[stop_a : start_b + 1] == lb)[0])
        out.append((k, la, lb))
    # a change at the track's edge, its old or new lane held less than ``stay`` frames
    edges = [runs[0], runs[-1]] if len(runs) > 1 else []
    for r in edges:
        if r[2] - r[1] < stay:
            report.lane_changes_found += 1
            report.skipped_unstable += 1
    return out


def _pieces(lane: np.ndarray, on: np.ndarray, stay: int, min_len: int, report: CommonRoadReport):
    """``(start, stop, k, kind, la, lb)`` of each usable piece of one vehicle (row indices).

    The vehicle's longest run on the driving lanes is cut at the midpoints between its changes;
    a piece holds one change (``left`` / ``right``, ``k`` its crossing frame) or none (``keep``,
    ``k`` its middle frame).
    """
    runs = _runs(on)
    if not runs:
        report.vehicles_off_lanes += 1
        return []
    a, b = max(runs, key=lambda r: r[1] - r[0])
    ln = lane[a:b]
    changes = _changes(ln, stay, report)
    if not changes:
        if len(_lane_runs(ln)) > 1:
            return []  # a lane wavering without a held change is neither a change nor a keep
        if b - a >= min_len:
            return [(a, b, a + (b - a) // 2, "keep", int(ln[0]), int(ln[0]))]
        report.pieces_too_short += 1
        return []
    ks = [k for k, _, _ in changes]
    cuts = [0] + [(ks[i] + ks[i + 1]) // 2 for i in range(len(ks) - 1)] + [b - a]
    out = []
    for i, (k, la, lb) in enumerate(changes):
        lo, hi = cuts[i], cuts[i + 1]
        if hi - lo < min_len:
            report.pieces_too_short += 1
            continue
        out.append((a + lo, a + hi, a + k, "left" if lb < la else "right", la, lb))
    return out


def _open(path: Path):
    """The ``Scenario`` of a CommonRoad file, its time step checked."""
    Reader = _reader()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario, _ = Reader(str(path)).open()
    except Exception as e:
        raise SchemaError(
            f"{path}: not a readable CommonRoad file ({type(e).__name__}: {e})"
        ) from e
    dt = float(getattr(scenario, "dt", DT) or 0.0)
    if abs(dt - DT) > 1e-9:
        raise SchemaError(
            f'{path}: <commonRoad timeStepSize="{dt}">: the project\'s frames are {DT} s; '
            "resample the scenario first"
        )
    return scenario


@dataclass
class _Road:
    number: dict  # lanelet id -> lane number
    kinds: dict  # "main", "auxiliary", "ramp" -> lane numbers
    frame: RoadFrame
    site: str
    width: float  # median width of the main lanes, m


def _road(scenario, main_lanes, where: str) -> _Road:
    bench = str(scenario.scenario_id).upper()
    site = "us101" if "US101" in bench else "i80" if "I80" in bench else "default"
    lanes_main = main_lanes or (MAIN_LANES[site] if site != "default" else None)
    net = scenario.lanelet_network
    try:
        number, kinds = lane_numbers(net, lanes_main)
    except SchemaError as e:
        raise SchemaError(f"{where}: {e}") from None
    widths = [
        float(np.median(np.linalg.norm(ll.left_vertices - ll.right_vertices, axis=1)))
        for ll in net.lanelets
        if number[ll.lanelet_id] in kinds["main"]
    ]
    width = float(np.median(widths)) if widths else LANE_WIDTH
    return _Road(number, kinds, RoadFrame(_reference_line(net, number)), site, width)


def _file_scenarios(tab, road: _Road, meta: dict, stay, min_len, max_range, report):
    """Tracks and scenario rows of every usable piece of every vehicle of one file."""
    rec = {
        c: tab[k].to_numpy(np.int64)
        for c, k in (("vid", "vid"), ("frame", "frame"), ("lane", "lane"))
    }
    vals = tab[["x", "y", "vx", "vy", "ax", "ay", "length", "width"]].to_numpy(np.float64)
    ok = np.ones(len(tab), bool)
    by_frame = rows_by_frame(rec["frame"])
    aux = set(road.kinds["auxiliary"])
    driving = list(set(road.kinds["main"]) | aux)
    starts = np.flatnonzero(np.r_[True, rec["vid"][1:] != rec["vid"][:-1]])
    stops = np.r_[starts[1:], len(tab)]
    tracks, rows = [], []
    for a, b in zip(starts, stops, strict=True):
        on = np.isin(rec["lane"][a:b], driving)
        for lo, hi, k, kind, la, lb in _pieces(rec["lane"][a:b], on, stay, min_len, report):
            v, ref = int(rec["vid"][a]), int(rec["frame"][a + k])
            name = f"cr-{meta['bench']}-{v}-{ref}" + ("-keep" if kind == "keep" else "")
            near = np.arange(min(la, lb) - 1, max(la, lb) + 2)
            ego_rows = np.arange(a + lo, a + hi)
            tracks.append(
                _event_tracks(rec, vals, ok, by_frame, ego_rows, near, name, ref, max_range)
            )
            if kind == "keep":
                report.keeps += 1
            else:
                report.lane_changes_kept += 1
                report.lane_changes_auxiliary += int(la in aux or lb in aux)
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
                    ego_vehicle_id=v,
                    reference_frame_id=ref,
                )
            )
    return tracks, rows


def read_commonroad_file(
    path: str | os.PathLike,
    main_lanes: tuple[int, ...] | None = None,
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    report: CommonRoadReport | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Tracks, scenario rows and the velocity check of one CommonRoad file (no split)."""
    path = Path(path)
    report = report if report is not None else CommonRoadReport()
    scenario = _open(path)
    road = _road(scenario, main_lanes, str(path))
    tab = _vehicle_table(scenario, road.frame, road.number, str(path))
    sid = scenario.scenario_id
    report.files += 1
    report.vehicles += int(tab["vid"].nunique())
    report.lanes[str(sid)] = road.kinds
    meta = {
        "bench": str(sid),
        "file": path.name,
        "map": f"{sid.country_id}_{sid.map_name}-{sid.map_id}",
    }
    stay = int(round(min_stay_s / DT))
    min_len = int(round(min_track_s / DT)) + 1
    tracks, rows = _file_scenarios(tab, road, meta, stay, min_len, max_range, report)
    return (
        pd.concat(tracks, ignore_index=True) if tracks else pd.DataFrame(),
        pd.DataFrame(rows),
        _velocity_check(tab),
    )


def read_commonroad(
    path: str | os.PathLike,
    main_lanes: tuple[int, ...] | None = None,
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    split_seed: int | None = 0,
    split_fractions=(0.6, 0.2, 0.2),
    progress: bool = False,
) -> tuple[ScenarioSet, CommonRoadReport]:
    """Read a CommonRoad file or a folder of them into one scenario set (schema version 2).

    ``split_seed`` assigns train/val/test per map id (``None``: no split). Returns the set and
    a :class:`CommonRoadReport`.
    """
    from tqdm.auto import tqdm

    files = commonroad_files(path)
    report = CommonRoadReport()
    tracks, rows, checks = [], [], []
    for f in tqdm(files, disable=not progress, desc="commonroad files"):
        tr, sc, chk = read_commonroad_file(
            f, main_lanes, min_track_s, min_stay_s, max_range, report
        )
        if len(sc):
            tracks.append(tr)
            rows.append(sc)
        checks.append(chk)
    if not rows:
        raise SchemaError(
            f"{path}: no vehicle with a usable piece of at least {min_track_s} s on the lanes "
            f"(vehicles {report.vehicles}, too short {report.pieces_too_short}, unstable changes "
            f"{report.skipped_unstable})"
        )
    n = sum(c["pairs"] for c in checks)
    report.velocity_check = {
        k: float(np.sqrt(sum(c[k] ** 2 * c["pairs"] for c in checks) / max(n, 1)))
        for k in ("rms_vx", "rms_vy")
    }
    report.velocity_check.update(
        {
            k: float(sum(c[k] * c["pairs"] for c in checks) / max(n, 1))
            for k in ("mean_vx", "mean_vy")
        }
    )
    report.velocity_check["pairs"] = n
    meta = {
        "reader": "commonroad",
        "file": str(path),
        "report": report.as_dict(),
        "road_frame": (
            "curvilinear along lane 1's left bound (0.5 m resampling, 2 m Gaussian smoothing); "
            "x right of it, y arc length; front centres"
        ),
        "settings": {"min_track_s": min_track_s, "min_stay_s": min_stay_s, "max_range": max_range},
    }
    sset = ScenarioSet(
        pd.concat(tracks, ignore_index=True), pd.concat(rows, ignore_index=True), meta, str(path)
    )
    if split_seed is not None:
        sset = sset.with_split(split_fractions, seed=split_seed, group="map", stratify=True)
    return sset, report
