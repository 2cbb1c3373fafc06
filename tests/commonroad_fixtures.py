"""Small CommonRoad files written with ``commonroad-io``, with known road coordinates.

A road of ``n_lanes`` lanes of ``width`` metres, straight (at ``angle`` to the map's x axis) or
bending left on an arc of radius ``radius``; vehicles are given by their *front centre* in road
coordinates (lateral ``x`` from lane 1's left marking, positive right; ``y`` along the road) as
functions of time, and written as CommonRoad states (shape centre, orientation, speed), so a
reader's output can be checked against the functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

DT = 0.1


@dataclass
class Road:
    n_lanes: int = 3
    width: float = 3.5
    length: float = 400.0
    angle: float = 0.5  # rad, heading of a straight road in the map
    radius: float | None = None  # a left bend of this radius instead of a straight road
    origin: tuple = (10.0, -20.0)
    lanelet_length: float = 100.0  # each lane is a chain of lanelets of this length
    opposite: int = 0  # lanes of a carriageway the other way, left of lane 1 (x < -median)
    median: float = 2.0  # m between the two carriageways
    ends: dict | None = None  # lane -> number of lanelet segments it has (a lane that ends)
    lone_segment: int | None = None  # a segment written without adjacency links (as MONA's)

    def to_map(self, x, y):
        """Map coordinates of road coordinates (x right of lane 1's left marking, y along)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        o = np.asarray(self.origin, float)
        if self.radius is None:
            t = np.array([np.cos(self.angle), np.sin(self.angle)])
            n = np.array([np.sin(self.angle), -np.cos(self.angle)])  # right of travel
            return o + y[..., None] * t + x[..., None] * n
        phi = self.angle + y / self.radius
        centre = o + self.radius * np.array([-np.sin(self.angle), np.cos(self.angle)])
        radial = np.stack([np.sin(phi), -np.cos(phi)], -1)  # from the centre to the road
        return centre + (self.radius + x)[..., None] * radial

    def from_map(self, p):
        """Road coordinates ``(x, y)`` of map points ``p [N, 2]`` (the inverse of to_map)."""
        p = np.asarray(p, float) - np.asarray(self.origin, float)
        if self.radius is None:
            t = np.array([np.cos(self.angle), np.sin(self.angle)])
            n = np.array([np.sin(self.angle), -np.cos(self.angle)])
            return p @ n, p @ t
        centre = self.radius * np.array([-np.sin(self.angle), np.cos(self.angle)])
        q = p - centre
        phi = np.arctan2(q[:, 0], -q[:, 1])
        return np.hypot(q[:, 0], q[:, 1]) - self.radius, (phi - self.angle) * self.radius


def _lanelets(road: Road):
    from commonroad.scenario.lanelet import Lanelet, LaneletType

    cuts = np.arange(0.0, road.length + 1e-9, road.lanelet_length)
    out = []
    n_seg = len(cuts) - 1

    def lid(lane, seg):
        return 100 * lane + seg + 1

    ends = road.ends or {}

    def exists(lane, seg):
        return 1 <= lane <= road.n_lanes and seg < ends.get(lane, n_seg)

    def lone(seg):
        return road.lone_segment is not None and seg == road.lone_segment

    for lane in range(1, road.n_lanes + 1):
        for seg in range(ends.get(lane, n_seg)):
            ys = np.linspace(cuts[seg], cuts[seg + 1], 41)
            left = road.to_map(np.full_like(ys, (lane - 1) * road.width), ys)
            right = road.to_map(np.full_like(ys, lane * road.width), ys)
            has_l, has_r = exists(lane - 1, seg) and not lone(seg), exists(lane + 1, seg)
            has_r = has_r and not lone(seg)
            out.append(
                Lanelet(
                    left_vertices=left,
                    center_vertices=(left + right) / 2,
                    right_vertices=right,
                    lanelet_id=lid(lane, seg),
                    predecessor=[lid(lane, seg - 1)] if seg > 0 else None,
                    successor=[lid(lane, seg + 1)] if exists(lane, seg + 1) else None,
                    adjacent_left=lid(lane - 1, seg) if has_l else None,
                    adjacent_left_same_direction=True if has_l else None,
                    adjacent_right=lid(lane + 1, seg) if has_r else None,
                    adjacent_right_same_direction=True if has_r else None,
                    lanelet_type={LaneletType.HIGHWAY},
                )
            )
    for lane in range(
        1, road.opposite + 1
    ):  # driving towards decreasing y, its left at x > its right
        for seg in range(n_seg):
            ys = np.linspace(cuts[seg + 1], cuts[seg], 41)
            xl, xr = -road.median - (lane - 1) * road.width, -road.median - lane * road.width
            left, right = (
                road.to_map(np.full_like(ys, xl), ys),
                road.to_map(np.full_like(ys, xr), ys),
            )
            oid = 5000 + lid(lane, seg)
            out.append(
                Lanelet(
                    left_vertices=left,
                    center_vertices=(left + right) / 2,
                    right_vertices=right,
                    lanelet_id=oid,
                    predecessor=[oid + 1] if seg < n_seg - 1 else None,
                    successor=[oid - 1] if seg > 0 else None,
                    adjacent_left=lid(1, seg) if lane == 1 else oid - 100,
                    adjacent_left_same_direction=lane != 1,
                    adjacent_right=oid + 100 if lane < road.opposite else None,
                    adjacent_right_same_direction=True if lane < road.opposite else None,
                    lanelet_type={LaneletType.HIGHWAY},
                )
            )
    return out


def vehicle_states(road: Road, x_of_t, y_of_t, steps, length: float, dt: float = DT):
    """CommonRoad states (centre, orientation, speed) of a front centre moving as given."""
    t = np.asarray(steps, float) * dt
    h = 1e-3
    front = road.to_map(x_of_t(t), y_of_t(t))
    # a one-sided derivative: the state of a step depends on nothing after it
    vel = (front - road.to_map(x_of_t(t - h), y_of_t(t - h))) / h
    theta = np.arctan2(vel[:, 1], vel[:, 0])
    speed = np.linalg.norm(vel, axis=1)
    centre = front - length / 2 * np.stack([np.cos(theta), np.sin(theta)], -1)
    acc = np.r_[0.0, np.diff(speed) / dt] if len(speed) > 1 else np.zeros(1)  # backward
    return centre, theta, speed, acc


def write_scenario(
    path, road: Road, vehicles: list[dict], benchmark_id="DEU_Test-1_1_T-1", dt=DT, t0_step=0,
    turn=0.0, declared_dt=None,
):  # fmt: skip
    """Write a CommonRoad XML file. Each vehicle: ``id``, ``steps`` (time steps of the file),
    ``x``, ``y`` (functions of t, front centre in road coordinates), optional ``length`` /
    ``width``. The file's step k is at time ``(t0_step + k) * dt`` of the functions (a window of
    a longer recording); ``turn`` (rad) is added to every recorded orientation (a file whose
    orientations are measured in another projection than its positions); ``declared_dt``: the
    ``timeStepSize`` written, when it is not the motion's ``dt`` (a converter's mistake)."""
    from commonroad.common.common_scenario import ScenarioID
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import ExtendedPMState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    sc = Scenario(declared_dt or dt, ScenarioID.from_benchmark_id(benchmark_id, "2020a"))
    sc.add_objects(_lanelets(road))
    for v in vehicles:
        length, width = v.get("length", 4.5), v.get("width", 1.9)
        steps = np.asarray(v["steps"])
        c, th, sp, acc = vehicle_states(road, v["x"], v["y"], steps + t0_step, length, dt)
        th = th + turn
        states = [
            ExtendedPMState(
                time_step=int(k),
                position=c[i],
                velocity=float(sp[i]),
                orientation=float(th[i]),
                acceleration=float(acc[i]),
            )
            for i, k in enumerate(steps)
        ]
        shape = RectObstacleShape(width=width, length=length)
        init = InitialState(
            time_step=int(steps[0]),
            position=c[0],
            orientation=float(th[0]),
            velocity=float(sp[0]),
            acceleration=float(acc[0]),
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        sc.add_objects(
            DynamicObstacle(
                v["id"],
                ObstacleType.CAR,
                shape,
                init,
                TrajectoryPrediction(Trajectory(int(steps[1]), states[1:]), shape),
            )
        )
    w = CommonRoadFileWriter(
        sc,
        PlanningProblemSet(),
        author="arnp-pyro tests",
        affiliation="arnp-pyro",
        source="tests/commonroad_fixtures.py",
        tags=set(),
        file_format=FileFormat.XML,
    )
    path = Path(path)
    w.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return path


def change_x(x_from: float, x_to: float, t_mid: float, duration: float = 4.0):
    """A lateral move from ``x_from`` to ``x_to`` on a cosine profile centred at ``t_mid``."""

    def f(t):
        u = np.clip((np.asarray(t) - t_mid) / duration + 0.5, 0.0, 1.0)
        return x_from + (x_to - x_from) * (1 - np.cos(np.pi * u)) / 2

    return f


def const(v: float):
    return lambda t: np.full_like(np.asarray(t, float), v)


def line(y0: float, speed: float):
    return lambda t: y0 + speed * np.asarray(t, float)


def standard_vehicles(width: float = 3.5) -> list[dict]:
    """An ego changing from lane 2 to lane 1 at about t = 5 s, a vehicle keeping lane 1 ahead
    of it, and one on lane 3 that appears only at step 30 (absent before)."""
    return [
        {
            "id": 1,
            "steps": np.arange(0, 121),
            "x": change_x(1.5 * width, 0.5 * width, 5.0),
            "y": line(60.0, 20.0),
        },
        {
            "id": 2,
            "steps": np.arange(0, 121),
            "x": const(0.5 * width + 0.2),
            "y": line(110.0, 18.0),
        },
        {
            "id": 3,
            "steps": np.arange(30, 121),
            "x": const(2.5 * width - 0.3),
            "y": line(75.0, 21.0),
            "length": 12.0,
            "width": 2.5,
        },
    ]
