"""The vehicles of a CommonRoad scenario as tracks on its road: recorded states resampled
causally to 10 Hz, corrected for an orientation offset, put on the map's lanes, optionally
filtered causally, turned into the road frame and checked against their own positions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from arnp_pyro.data.schema import (
    DT,
    SchemaError,
    causal_diff,
)

#: a recording's orientation offset from its direction of motion above this is corrected (deg)
ORIENTATION_TOLERANCE_DEG = 0.5


def resample_causal(t: np.ndarray, rec: dict, dt_out: float = DT) -> tuple[np.ndarray, dict]:
    """States recorded at times ``t`` [n] (s, increasing, one contiguous track) at every
    multiple of ``dt_out`` from the first to the last, **causally**: each output frame takes
    the latest recorded state at or before it and moves its position on along the recorded
    heading at the recorded speed for the time since (orientation, speed and acceleration
    held). No frame depends on a state recorded after it, so the task builder's cut between
    history and future stays honest at any recording rate; a frame on a recorded instant is
    that state exactly. Returns ``(frame index [m], states [m] of px, py, theta, v, acc)``.
    """
    t = np.asarray(t, np.float64)
    first, last = int(np.ceil(t[0] / dt_out - 1e-6)), int(np.floor(t[-1] / dt_out + 1e-6))
    frames = np.arange(first, last + 1)
    tf = frames * dt_out
    i = np.searchsorted(t, tf + 1e-6, side="right") - 1  # the latest recorded state <= tf
    tau = np.clip(tf - t[i], 0.0, None)
    out = {k: np.asarray(rec[k])[i] for k in ("px", "py", "theta", "v", "acc")}
    out["px"] = out["px"] + out["v"] * np.cos(out["theta"]) * tau
    out["py"] = out["py"] + out["v"] * np.sin(out["theta"]) * tau
    return frames, out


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


def obstacle_samples(scenario, where: str, offset: int = 0) -> dict[int, dict]:
    """Every vehicle's recorded states (:func:`_states`), with ``t`` the recording's time (s)
    of each: ``(offset + time step) * timeStepSize``."""
    out = {}
    for ob in sorted(scenario.dynamic_obstacles, key=lambda o: o.obstacle_id):
        r = _states(ob, where)
        r["t"] = (r["step"] + offset) * float(scenario.dt)
        out[ob.obstacle_id] = r
    return out


def merge_samples(parts: list[dict]) -> dict[int, dict]:
    """One vehicle's states from several windows of a recording, in time order, each instant
    once (vehicle ids persist across the windows of a recording)."""
    out: dict[int, dict] = {}
    for part in parts:
        for vid, r in part.items():
            if vid not in out:
                out[vid] = dict(r)
                continue
            o = out[vid]
            keep = ~np.isin(np.round(r["t"], 6), np.round(o["t"], 6))
            for k, v in r.items():
                if isinstance(v, np.ndarray) and len(v) == len(r["t"]):
                    o[k] = np.concatenate([o[k], v[keep]])
            order = np.argsort(o["t"], kind="stable")
            for k, v in list(o.items()):
                if isinstance(v, np.ndarray) and len(v) == len(order):
                    o[k] = v[order]
    return out


#: time steps a recording may have (s): a file whose positions move at its recorded speeds only
#: on another step of this list has that step (:func:`time_step_from_motion`)
COMMON_STEPS = (0.01, 0.02, 0.025, 0.04, 0.05, 0.1, 0.2, 0.25, 0.5, 1.0)


def time_step_from_motion(samples: dict, dt: float, min_speed: float = 2.0):
    """The time step at which a recording's positions move at its recorded speeds, when it is
    not the declared ``dt``: the median over consecutive recorded states of moving vehicles of
    distance / (speed x ``dt``), times ``dt``, if that median is off 1 by more than 10 %, the
    middle half of the ratios within 10 % of it, and the step within 5 % of one of
    :data:`COMMON_STEPS` (``commonroad-dataset-converter`` 2025.1 writes
    ``timeStepSize="0.04"`` for INTERACTION's 10 Hz frames). None otherwise."""
    ratios = []
    for r in samples.values():
        if len(r["t"]) < 2:
            continue
        d = np.hypot(np.diff(r["px"]), np.diff(r["py"]))
        v = (r["v"][1:] + r["v"][:-1]) / 2
        steps = np.diff(r["t"]) / dt
        ok = (v > min_speed) & (steps > 0)
        ratios.append(d[ok] / (v[ok] * np.diff(r["t"])[ok]))
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    if len(ratios) < 20:
        return None
    med = float(np.median(ratios))
    q1, q3 = np.percentile(ratios, [25, 75])
    if abs(med - 1) <= 0.1 or (q3 - q1) > 0.2 * med:
        return None
    step = dt * med
    near = min(COMMON_STEPS, key=lambda c: abs(c - step))
    return near if abs(near - step) <= 0.05 * near else None


def orientation_offset(samples: dict, min_speed: float = 2.0) -> float:
    """The recording's constant offset (rad) of the direction of motion from the recorded
    orientation: the median over every pair of consecutive states of a vehicle moving faster
    than ``min_speed``. A file whose orientations were measured in another map projection than
    its positions (MONA: about -1.9 deg, the meridian convergence between UTM zone 32 and the
    site's own transverse Mercator) shows it as a steady sideways drift of 0.5 m/s at 16 m/s."""
    out = []
    for r in samples.values():
        if len(r["t"]) < 2:
            continue
        d = np.diff(np.stack([r["px"], r["py"]], -1), axis=0)
        dt = np.diff(r["t"])
        fast = (np.linalg.norm(d, axis=1) / dt > min_speed) & (np.diff(r["t"]) > 0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        out.append(np.angle(np.exp(1j * (heading - r["theta"][:-1])))[fast])
    diffs = np.concatenate(out) if out else np.zeros(0)
    return float(np.median(diffs)) if len(diffs) else 0.0


def tracks_on_map(samples: dict, network, dt: float) -> list[dict]:
    """Each vehicle's contiguous runs resampled to the project's frames
    (:func:`resample_causal`), with their front centres and the lanelets under them, and the
    recorded instants they came from (``rec``: times, front centres, orientations, speeds)."""
    out = []
    for vid in sorted(samples):
        r = samples[vid]
        t = r["t"]
        cut = np.flatnonzero(np.diff(t) > 1.5 * dt) + 1  # a vehicle missing from a window
        for a, b in zip(np.r_[0, cut], np.r_[cut, len(t)], strict=True):
            frames, st = resample_causal(
                t[a:b], {k: r[k][a:b] for k in ("px", "py", "theta", "v", "acc")}
            )
            if not len(frames):  # recorded between two of the project's frames only
                continue
            length, width = float(r["length"][a]), float(r["width"][a])
            ahead = length / 2 - r["shift"]  # from the state's position to the front centre
            front = _front(st["px"], st["py"], st["theta"], ahead)
            hits = network.find_lanelet_by_position(list(front))
            rec = {"t": t[a:b], "theta": r["theta"][a:b], "v": r["v"][a:b],
                   "front": _front(r["px"][a:b], r["py"][a:b], r["theta"][a:b], ahead)}  # fmt: skip
            out.append(dict(vid=vid, frame=frames, front=front, hits=hits, length=length,
                            width=width, rec=rec, **st))  # fmt: skip
    return out


def _front(px, py, theta, ahead: float) -> np.ndarray:
    """Front centres [n, 2] of states at ``(px, py)`` heading ``theta``."""
    return np.stack([px + ahead * np.cos(theta), py + ahead * np.sin(theta)], -1)


def _lanes_on(track: dict, road) -> np.ndarray:
    """The lane number of each frame of a track on ``road`` (-1: not on its lanelets)."""
    return np.array(
        [min((road.number[h] for h in hs if h in road.number), default=-1) for hs in track["hits"]]
    )


#: ``ending``: the frame's lanelet is on a lane that ends
#: (:func:`~.commonroad_roads.ending_lanelets`)
_TABLE = ("vid", "frame", "x", "y", "vx", "vy", "ax", "ay", "length", "width", "lane", "ending")


def road_velocities(road, xy, theta, v):
    """Road-frame front centres ``x``, ``y`` and velocities ``vx``, ``vy`` of states at map
    points ``xy`` [n, 2] heading ``theta`` at speed ``v``."""
    x, y, _ = road.frame.project(xy)
    psi, kappa = road.frame.heading_at(y), road.frame.curvature_at(y)
    dpsi = np.angle(np.exp(1j * (theta - psi)))
    vx = v * np.sin(-dpsi)
    vy = v * np.cos(dpsi) / np.clip(1.0 + kappa * x, 0.5, 2.0)
    return x, y, vx, vy, dpsi


def _filtered(tracks: list[dict], road, smooth: tuple, dt: float) -> list[tuple]:
    """Each track's ``x, y, vx, vy, ax, ay`` at its frames from the causal Kalman filter of
    its recorded instants (:mod:`arnp_pyro.data.smoothing`; ``smooth``: the lateral and the
    longitudinal :class:`KalmanNoise`): at a frame between two instants, the filter's state
    at the earlier one, moved on at constant acceleration."""
    from ..smoothing import filter_tracks

    meas = [road_velocities(road, tr["rec"]["front"], tr["rec"]["theta"], tr["rec"]["v"])
            for tr in tracks]  # fmt: skip
    lat, _ = filter_tracks([np.stack([m[0], m[2]], -1) for m in meas], dt, smooth[0])
    lon, _ = filter_tracks([np.stack([m[1], m[3]], -1) for m in meas], dt, smooth[1])
    out = []
    for tr, s_x, s_y in zip(tracks, lat, lon, strict=True):
        tf = tr["frame"] * DT
        j = np.searchsorted(tr["rec"]["t"], tf + 1e-6, side="right") - 1  # latest instant <= tf
        tau = np.clip(tf - tr["rec"]["t"][j], 0.0, None)  # [m] s since it
        (x, vx, ax), (y, vy, ay) = _moved_on(s_x[j], tau), _moved_on(s_y[j], tau)
        out.append((x, y, vx, vy, ax, ay))
    return out


def _moved_on(state: np.ndarray, tau: np.ndarray):
    """Position, velocity and acceleration of filtered states ``[m, 3]`` moved on ``tau`` [m]
    seconds at constant acceleration."""
    p, v, a = state[:, 0], state[:, 1], state[:, 2]
    return p + v * tau + a * tau**2 / 2, v + a * tau, a


def road_table(tracks: list[dict], road, owner: list[int], lanes: list, index: int,
                smooth: tuple | None = None, dt: float = DT):  # fmt: skip
    """One row per (vehicle, frame) of the tracks that ``owner`` gives to road ``index``:
    road-frame front-centre states and lane (``lanes``: each track's lanes on each road);
    with ``smooth``, positions, velocities and accelerations from the causal Kalman filter
    of the recorded instants (``dt`` apart) instead (:func:`_filtered`)."""
    mine = [(tr, ln[index]) for tr, own, ln in zip(tracks, owner, lanes, strict=True)
            if own == index]  # fmt: skip
    if not mine:
        return pd.DataFrame({c: [] for c in _TABLE})
    if smooth is not None:
        states = _filtered([tr for tr, _ in mine], road, smooth, dt)
    else:
        states = []
        for tr, _ in mine:
            x, y, vx, vy, dpsi = road_velocities(road, tr["front"], tr["theta"], tr["v"])
            states.append((x, y, vx, vy, causal_diff(vx), tr["acc"] * np.cos(dpsi)))
    parts = []
    ending = getattr(road, "ending", frozenset())
    for (tr, lane), (x, y, vx, vy, ax, ay) in zip(mine, states, strict=True):
        n = len(x)
        on_end = np.array([any(h in ending for h in hs) for hs in tr["hits"]], bool)
        cols = (tr["vid"], tr["frame"], x, y, vx, vy, ax, ay, np.full(n, tr["length"]),
                np.full(n, tr["width"]), lane, on_end)  # fmt: skip
        parts.append(pd.DataFrame(dict(zip(_TABLE, cols, strict=True))))
    return pd.concat(parts, ignore_index=True)


def owners(tracks: list[dict], roads: list) -> tuple[list[int], list[list[np.ndarray]]]:
    """The road (carriageway) of each track, the one whose lanelets hold most of its frames (a
    track on no lanelet goes with the main road, and is reported off the lanes there), and each
    track's lane numbers on every road."""
    owner, lanes = [], []
    for tr in tracks:
        ln = [_lanes_on(tr, r) for r in roads]
        on = [int((x >= 0).sum()) for x in ln]
        owner.append(int(np.argmax(on)) if max(on) > 0 else 0)
        lanes.append(ln)
    return owner, lanes


def check_velocities(tab: pd.DataFrame) -> dict:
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
