"""Reader of INTERACTION recordings (Zhan et al., 2019: drone recordings at 10 Hz of merges,
roundabouts and intersections, each location with a Lanelet2 map), read from a local copy.
Nothing of them is in this repository (their licence forbids it): point the reader at yours.

The data set's layout (``INTERACTION-Dataset-DR-v1_0``)::

    maps/<LOCATION>.osm
    recorded_trackfiles/<LOCATION>/vehicle_tracks_NNN.csv

``vehicle_tracks_NNN.csv``: ``track_id, frame_id, timestamp_ms, agent_type, x, y, vx, vy,
psi_rad, length, width`` (centres, m, in the map's projected frame; velocities in that frame;
``psi_rad`` the heading). The reader takes the data set's folder, one location's folder (the map
found in ``../../maps/``, or beside the tracks), or one tracks file, and ``map_path`` names a map
elsewhere.

What it does:

1. **The map with Lanelet2** (``lanelet2``, the map format's own library: an optional extra,
   ``pip install 'arnp-pyro[interaction]'``): the ``.osm`` file is loaded with the data set's
   projection (UTM from the origin ``lat 0, lon 0``), its routing graph for vehicles (German
   rules) gives each lanelet its successors and its left and right neighbours (lane changes
   allowed or not); each lanelet becomes a lanelet of a ``commonroad-io`` network, bounds
   resampled to the same number of points.
2. **Then as CommonRoad** (:func:`~arnp_pyro.data.readers.commonroad.read_recording`): lanes
   numbered from the carriageway's left, one road per driving direction, a curvilinear road
   frame, 10 Hz kept as it is (any other rate resampled causally), lanes from the lanelet
   under each front centre, every vehicle an ego in turn, changes held 1 s on both sides.
   A change out of a lane that ends beside one that goes on (an on-ramp's acceleration lane,
   a lane dropped at a merge: :func:`~arnp_pyro.data.readers.commonroad_roads.ending_lanelets`)
   is a merge: ``merge`` in the scenarios table, counted apart in the report.
3. **Split by time blocks** of each recording (96 s, 8 s apart), vehicles kept apart.

The recorded speed is the norm of ``(vx, vy)``; the heading ``psi_rad``; the acceleration the
backward difference of the speed (nothing after a frame enters it). Errors name the file, the
column and the row: a missing column, a non-number, frames out of order within a track, a map
that Lanelet2 cannot read or that has no lanelet. Tracks on no lanelet of the map are reported
(``vehicles_off_lanes``) and dropped.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.schema import SchemaError

from .commonroad import (
    BLOCK_S,
    GAP_S,
    CommonRoadReport,
    Recording,
    check_blocks,
    read_recording,
    scenario_set_of,
)
from .csv_checks import check_header, check_order, numeric_columns

__all__ = [
    "TRACK_COLUMNS",
    "interaction_recordings",
    "is_interaction_folder",
    "lanelet2_network",
    "read_interaction",
]

TRACK_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy",
                 "psi_rad", "length", "width")  # fmt: skip
_NUMBERS = tuple(c for c in TRACK_COLUMNS if c != "agent_type")
_NAME = re.compile(r"^vehicle_tracks_(\d+)\.csv$")
_INSTALL = (
    "the INTERACTION reader needs lanelet2 and commonroad-io: pip install "
    "'arnp-pyro[interaction]' (or pip install lanelet2 commonroad-io)"
)


def _lanelet2():
    try:
        import lanelet2
        import lanelet2.io
        import lanelet2.projection
        import lanelet2.routing
        import lanelet2.traffic_rules
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError(_INSTALL) from e
    return lanelet2


def _map_of(folder: Path, location: str) -> Path | None:
    for cand in (folder.parent.parent / "maps" / f"{location}.osm", folder / f"{location}.osm"):
        if cand.exists():
            return cand
    beside = sorted(folder.glob("*.osm"))
    return beside[0] if len(beside) == 1 else None


def interaction_recordings(path, map_path=None) -> list[tuple[str, Path, Path]]:
    """``(location, tracks file, map)`` of every ``vehicle_tracks_NNN.csv`` under ``path`` (the
    data set's folder, a location's folder or one file), in order; ``map_path`` the map of all
    of them. A clear error when there is none, or a location has no map."""
    p = Path(path)
    if not p.exists():
        raise SchemaError(f"{p}: no such file or folder")
    if p.is_file():
        if not _NAME.match(p.name):
            raise SchemaError(f"{p}: not an INTERACTION tracks file (vehicle_tracks_NNN.csv)")
        files = [p]
    else:
        root = p / "recorded_trackfiles" if (p / "recorded_trackfiles").is_dir() else p
        files = sorted(f for f in root.rglob("vehicle_tracks_*.csv") if _NAME.match(f.name))
    if not files:
        raise SchemaError(f"{p}: no INTERACTION recording (vehicle_tracks_NNN.csv) in it")
    out = []
    for f in files:
        location = f.parent.name
        osm = Path(map_path) if map_path is not None else _map_of(f.parent, location)
        if osm is None or not osm.exists():
            raise SchemaError(f"{f}: no Lanelet2 map {location}.osm in ../../maps/ or beside it "
                              "(name one with --map)")  # fmt: skip
        out.append((location, f, osm))
    return out


def is_interaction_folder(path) -> bool:
    """Whether ``path`` holds INTERACTION tracks files (``vehicle_tracks_NNN.csv``; a missing
    map is the reader's error, which says where it looked)."""
    p = Path(path)
    if p.is_file():
        return bool(_NAME.match(p.name))
    if not p.is_dir():
        return False
    return any(_NAME.match(f.name) for f in p.rglob("vehicle_tracks_*.csv"))


def _resampled_bounds(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both bounds at the same number of points, evenly along each one's length."""
    n = max(len(left), len(right), 2)

    def at(p):
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        u = np.linspace(0.0, s[-1], n)
        return np.stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])], -1)

    return at(left), at(right)


def lanelet2_network(osm: str | os.PathLike, origin=(0.0, 0.0)):
    """The lanelets of a Lanelet2 map as a ``commonroad-io`` ``LaneletNetwork``: bounds in the
    map's projected frame (UTM from ``origin`` (lat, lon), the INTERACTION convention),
    successors and left/right neighbours from Lanelet2's routing graph for vehicles."""
    ll2 = _lanelet2()
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork

    osm = Path(osm)
    proj = ll2.projection.UtmProjector(ll2.io.Origin(float(origin[0]), float(origin[1])))
    try:
        lmap, _errors = ll2.io.loadRobust(str(osm), proj)
    except Exception as e:
        raise SchemaError(f"{osm}: not a readable Lanelet2 map ({type(e).__name__}: {e})") from e
    lanelets = list(lmap.laneletLayer)
    if not lanelets:
        raise SchemaError(f"{osm}: the map has no lanelet")
    rules = ll2.traffic_rules.create(ll2.traffic_rules.Locations.Germany,
                                     ll2.traffic_rules.Participants.Vehicle)  # fmt: skip
    graph = ll2.routing.RoutingGraph(lmap, rules)
    out = []
    for ll in lanelets:
        if not rules.canPass(ll):
            continue  # a pedestrian path, a lanelet driven the other way only: not a lane
        left = np.array([(p.x, p.y) for p in ll.leftBound], np.float64)
        right = np.array([(p.x, p.y) for p in ll.rightBound], np.float64)
        if len(left) < 2 or len(right) < 2:
            raise SchemaError(f"{osm}: lanelet id={ll.id}: a bound has fewer than 2 points")
        left, right = _resampled_bounds(left, right)
        nb_l = graph.left(ll) or graph.adjacentLeft(ll)
        nb_r = graph.right(ll) or graph.adjacentRight(ll)
        out.append(Lanelet(
            left, (left + right) / 2, right, int(ll.id),
            predecessor=[int(x.id) for x in graph.previous(ll, False)],
            successor=[int(x.id) for x in graph.following(ll, False)],
            adjacent_left=int(nb_l.id) if nb_l is not None else None,
            adjacent_left_same_direction=True if nb_l is not None else None,
            adjacent_right=int(nb_r.id) if nb_r is not None else None,
            adjacent_right_same_direction=True if nb_r is not None else None,
        ))  # fmt: skip
    if not out:
        raise SchemaError(f"{osm}: no lanelet of the map is open to vehicles")
    return LaneletNetwork.create_from_lanelet_list(out)


def _tracks_table(path: Path) -> pd.DataFrame:
    """The needed columns of a tracks file, checked: present, numbers, frames in order."""
    check_header(path, TRACK_COLUMNS, "an INTERACTION recording")
    df = numeric_columns(pd.read_csv(path, usecols=list(TRACK_COLUMNS)), path, _NUMBERS)
    check_order(df, path, "track_id", "timestamp_ms", "track")
    return df


def _period(df: pd.DataFrame) -> float:
    """The recording period (s): the commonest step between a track's timestamps."""
    tid, ts = df["track_id"].to_numpy(), df["timestamp_ms"].to_numpy()
    d = np.diff(ts)[tid[1:] == tid[:-1]]
    return float(np.median(d)) / 1000.0 if len(d) else 0.1


def _samples(df: pd.DataFrame) -> dict[int, dict]:
    """Every track's recorded states as the CommonRoad pipeline takes them."""
    out = {}
    tid = df["track_id"].to_numpy()
    cut = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1], True])
    for a, b in zip(cut[:-1], cut[1:], strict=True):
        t = df["timestamp_ms"].to_numpy()[a:b] / 1000.0
        v = np.hypot(df["vx"].to_numpy()[a:b], df["vy"].to_numpy()[a:b])
        acc = np.r_[0.0, np.diff(v) / np.diff(t)] if b - a > 1 else np.zeros(1)
        n = b - a
        vid = int(tid[a])
        if vid in out:
            raise SchemaError(f"track {vid}: its rows are not together (sort by track_id)")
        out[vid] = {
            "t": t, "px": df["x"].to_numpy()[a:b], "py": df["y"].to_numpy()[a:b],
            "theta": df["psi_rad"].to_numpy()[a:b], "v": v, "acc": acc,
            "length": np.full(n, float(df["length"].iloc[a])),
            "width": np.full(n, float(df["width"].iloc[a])), "shift": 0.0,
        }  # fmt: skip
    return out


def read_interaction(
    path: str | os.PathLike,
    map_path: str | os.PathLike | None = None,
    origin=(0.0, 0.0),
    min_track_s: float = 6.0,
    min_stay_s: float = 1.0,
    max_range: float = 150.0,
    split_seed: int | None = 0,
    split_fractions=(0.6, 0.2, 0.2),
    block_s: float = BLOCK_S,
    gap_s: float = GAP_S,
    progress: bool = False,
) -> tuple:
    """Every INTERACTION recording under ``path`` (see the module's docstring) as one scenario
    set, split by time blocks of each recording, and the report (a
    :class:`~arnp_pyro.data.readers.commonroad.CommonRoadReport`)."""
    from tqdm.auto import tqdm

    check_blocks(block_s, gap_s)
    recs = interaction_recordings(path, map_path)
    networks: dict[Path, object] = {}
    report = CommonRoadReport()
    tracks, rows, checks = [], [], []
    for location, f, osm in tqdm(recs, desc="INTERACTION", disable=not progress):
        if osm not in networks:
            networks[osm] = lanelet2_network(osm, origin)
        df = _tracks_table(f)
        try:
            samples = _samples(df)
        except SchemaError as e:
            raise SchemaError(f"{f}: {e}") from None
        rid = _NAME.match(f.name).group(1)
        name = f"{location}-{rid}"
        rec = Recording(networks[osm], samples, _period(df), f"INTERACTION-{name}", name,
                        f.name, str(f), "interaction", stitched=True)  # fmt: skip
        tr, ro, ch = read_recording(rec, None, min_track_s, min_stay_s, max_range,
                                    (block_s, gap_s), report)  # fmt: skip
        for r in ro:
            r["source"], r["location"] = "interaction", location
        tracks += tr
        rows += ro
        checks += ch
    settings = {"min_track_s": min_track_s, "min_stay_s": min_stay_s, "max_range": max_range,
                "block_s": block_s, "gap_s": gap_s, "origin": list(origin)}  # fmt: skip
    meta = {"reader": "interaction", "file": str(path), "settings": settings,
            "road_frame": "curvilinear along lane 1's left bound of each carriageway (as "
                          "CommonRoad's); front centres; 10 Hz"}  # fmt: skip
    return scenario_set_of(path, tracks, rows, checks, report, meta, split_seed, split_fractions)
