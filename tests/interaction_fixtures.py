"""INTERACTION recordings written here from the published layout (no recording of the data set
is in this repository): a Lanelet2 map written with ``lanelet2`` itself (the data set's
projection: UTM from lat 0, lon 0) and ``vehicle_tracks_NNN.csv`` files with the published
columns, in ``<root>/maps/<LOCATION>.osm`` and ``<root>/recorded_trackfiles/<LOCATION>/``.

The map: a road along +x from 0 to 400 m in four 100 m segments, lanes 1 (y in [-3.5, 0]) and
2 ([-7, -3.5]) with a dashed line between them, an acceleration lane 3 ([-10.5, -7]) from 0 to
200 m that ends there beside lane 2 (a merge), and the other direction (towards -x) beside it:
its lane 1 in [5, 8.5], lane 2 in [8.5, 12].
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from arnp_pyro.data.readers.interaction import TRACK_COLUMNS

LOCATION = "DR_TST_Merging_XX"
W = 3.5
#: lane centres (map y) on the main direction and the other one
Y1, Y2, Y3 = -1.75, -5.25, -8.75
Y_OTHER = 6.75


def _smooth_step(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def change_y(ya: float, yb: float, t_cross: float, duration: float = 3.0):
    """A lateral move from ``ya`` to ``yb`` over ``duration`` s, half way at ``t_cross``."""
    return lambda t: ya + (yb - ya) * _smooth_step((t - t_cross) / duration + 0.5)


def const(v: float):
    return lambda t: np.full_like(t, v, dtype=np.float64)


def line(x0: float, speed: float):
    return lambda t: x0 + speed * t


def write_map(path) -> None:
    """The map of the module's docstring as a Lanelet2 ``.osm`` file."""
    import lanelet2
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d, getId
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    xs = [0.0, 100.0, 200.0, 300.0, 400.0]
    points = {}

    def pt(x, y):
        if (x, y) not in points:
            points[(x, y)] = Point3d(getId(), x, y, 0.0)
        return points[(x, y)]

    lines = {}

    def bound(x0, x1, y, kind):
        key = (min(x0, x1), max(x0, x1), y)
        if key not in lines:
            mid = [Point3d(getId(), x, y, 0.0) for x in np.linspace(x0, x1, 6)[1:-1]]
            tags = AttributeMap({"type": "line_thin", "subtype": kind})
            lines[key] = LineString3d(getId(), [pt(x0, y), *mid, pt(x1, y)], tags)
        ls = lines[key]
        return ls if x1 > x0 else ls.invert()

    tags = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes"}
    lmap = LaneletMap()
    for k in range(4):
        a, b = xs[k], xs[k + 1]
        edges = [(0.0, "solid"), (-W, "dashed"), (-2 * W, "dashed" if k < 2 else "solid")]
        if k < 2:
            edges.append((-3 * W, "solid"))
        for j in range(len(edges) - 1):  # towards +x: the left bound is the larger y
            left = bound(a, b, edges[j][0], edges[j][1])
            right = bound(a, b, edges[j + 1][0], edges[j + 1][1])
            lmap.add(Lanelet(getId(), left, right, AttributeMap(tags)))
        for y_l, y_r, kl, kr in ((5.0, 8.5, "solid", "dashed"), (8.5, 12.0, "dashed", "solid")):
            # towards -x: the left bound is the smaller y
            lmap.add(Lanelet(getId(), bound(b, a, y_l, kl), bound(b, a, y_r, kr),
                             AttributeMap(tags)))  # fmt: skip
    lanelet2.io.write(str(path), lmap, UtmProjector(Origin(0.0, 0.0)))


#: the vehicles of one 16 s repeat: id offset, x(t), y(t), first and last t (s)
def _vehicles():
    return [
        (1, line(5.0, 25.0), const(Y1), 0.0, 15.0),  # keeps lane 1
        (2, line(10.0, 24.0), change_y(Y2, Y1, 7.0), 0.0, 15.0),  # changes 2 -> 1 at 7 s
        (3, line(2.0, 22.0), change_y(Y3, Y2, 5.0), 0.0, 15.0),  # merges 3 -> 2 at 5 s
        (4, line(0.0, 20.0), const(Y2), 0.0, 16.0),  # keeps lane 2
        (5, line(395.0, -25.0), const(Y_OTHER), 0.0, 15.0),  # the other direction, lane 1
        (6, line(5.0, 20.0), const(-40.0), 0.0, 15.0),  # on no lanelet of the map
    ]


def tracks_table(repeats: int = 1, edit=None) -> pd.DataFrame:
    """``repeats`` copies of the vehicles, 16 s apart (ids 10 r + k), at 10 Hz, as the data
    set writes them (centres, velocities and heading in the map frame; frames from 1)."""
    rows = []
    for r in range(repeats):
        for k, fx, fy, t_a, t_b in _vehicles():
            t = np.round(np.arange(t_a, t_b + 1e-9, 0.1), 10)
            x, y = fx(t), fy(t)
            dt = 1e-3
            vx, vy = (fx(t + dt) - fx(t - dt)) / (2 * dt), (fy(t + dt) - fy(t - dt)) / (2 * dt)
            frame = np.round((t + 16.0 * r) * 10).astype(int) + 1
            rows.append(pd.DataFrame({
                "track_id": 10 * r + k, "frame_id": frame, "timestamp_ms": frame * 100,
                "agent_type": "car", "x": x, "y": y, "vx": vx, "vy": vy,
                "psi_rad": np.arctan2(vy, vx), "length": 4.6, "width": 1.9,
            }))  # fmt: skip
    tab = pd.concat(rows, ignore_index=True)[list(TRACK_COLUMNS)]
    return edit(tab) if edit is not None else tab


def write_dataset(root, repeats: int = 1, edit=None, recording: str = "000"):
    """The map and one tracks file under ``root`` in the data set's layout; returns ``root``."""
    from pathlib import Path

    root = Path(root)
    (root / "maps").mkdir(parents=True, exist_ok=True)
    folder = root / "recorded_trackfiles" / LOCATION
    folder.mkdir(parents=True, exist_ok=True)
    if not (root / "maps" / f"{LOCATION}.osm").exists():
        write_map(root / "maps" / f"{LOCATION}.osm")
    tracks_table(repeats, edit).to_csv(folder / f"vehicle_tracks_{recording}.csv", index=False)
    return root
