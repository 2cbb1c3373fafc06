"""The vehicles of a world: the fleet on every lane, its lane speed profiles and starting state,
and the ego's driver with its lateral motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schema import (
    DT,
)
from .config import SimConfig
from .motion import Lateral, first_order_filter, idm1


@dataclass
class Fleet:
    """The vehicles of one world (arrays over vehicles): lanes, sizes, IDM parameters."""

    lane0: np.ndarray  # origin lane of each vehicle
    ego: int
    n_ahead: int
    n_behind: int
    truck: np.ndarray
    length: np.ndarray
    width: np.ndarray
    T: np.ndarray  # IDM time headway
    s0: np.ndarray  # IDM standstill gap
    amax: np.ndarray
    bcomf: np.ndarray
    v0: np.ndarray  # desired speed
    weave: np.ndarray  # in-lane weaving amplitude

    def idm(self, i, v, gap, dv, T=None, s0=None) -> float:
        """The IDM acceleration of vehicle ``i`` at speeds ``v`` (its own headway and gap unless
        given)."""
        T = self.T[i] if T is None else T
        s0 = self.s0[i] if s0 is None else s0
        return idm1(v[i], self.v0[i], T, s0, self.amax[i], self.bcomf[i], gap, dv)


@dataclass
class Driver:
    """The ego's lane-change decision and its progress (mutated step by step)."""

    t_int: float  # intention time (s of simulation)
    politeness: float
    b_safe: float
    style: str  # courteous, assertive or neutral: how the target lane's follower reacts
    keep_ref: float  # a keep's t = 0
    duration: float
    abort_done: bool
    a_th: float = 0.1
    urgency_rate: float = 0.12
    s_min: float = 2.0
    started: int | None = None
    crossed: int | None = None
    abort_start: float | None = None
    x_start: float = 0.0
    drift_start: float = 0.0  # the drift done when the move starts (smooth_start)
    frac: float = 0.0  # the share of the move done


def draw_fleet(cfg: SimConfig, rng, lane_a: int, lanes: list, lane_v: dict) -> Fleet:
    """Own lane [ahead..., EGO, behind...], each adjacent lane a platoon."""
    n_ahead = 3 if rng.random() >= cfg.p_no_front else 0
    n_behind = 3 if rng.random() >= cfg.p_no_following else 0
    lane_of_veh = [lane_a] * (n_ahead + 1 + n_behind)
    for ln in lanes:
        if ln != lane_a:
            lane_of_veh += [ln] * cfg.vehicles_per_lane
    lane0 = np.array(lane_of_veh)
    n, ego = len(lane0), n_ahead
    truck = rng.random(n) < cfg.truck_fraction
    truck[ego] = rng.random() < cfg.truck_fraction / 2
    length = np.where(
        truck, rng.uniform(10.0, 18.0, n), np.clip(rng.normal(4.6, 0.45, n), 3.6, 6.0)
    )
    width = np.where(truck, rng.uniform(2.4, 2.6, n), np.clip(rng.normal(1.85, 0.12, n), 1.5, 2.2))
    T = rng.uniform(1.0, 1.9, n) * np.where(truck, 1.3, 1.0) * cfg.headway_scale
    s0 = rng.uniform(1.5, 3.0, n)
    amax = rng.uniform(0.8, 1.6, n) * np.where(truck, 0.6, 1.0)
    bcomf = rng.uniform(1.5, 2.5, n)
    v_mean = np.array([lane_v[ln] for ln in lane0])
    v0 = v_mean * rng.uniform(1.25, 1.6, n) + 2.0
    weave = cfg.weave_sd_median * np.exp(cfg.weave_sd_sigma * rng.normal(size=n))
    return Fleet(lane0, ego, n_ahead, n_behind, truck, length, width, T, s0, amax, bcomf, v0,
                  weave)  # fmt: skip


def lane_profiles(rng, reg, lanes: list, lane_v: dict, steps: int) -> dict:
    """Each lane's speed over time: stop-and-go oscillation and OU variation (the lane's head
    vehicle tracks it)."""
    t = np.arange(steps) * DT
    prof = {}
    for ln in lanes:
        amp = rng.uniform(*reg.osc_amplitude)
        per = rng.uniform(*reg.osc_period)
        ph = rng.uniform(0, 2 * np.pi)
        e = rng.normal(size=steps) * 0.6 * np.sqrt(2 * DT / 8.0)
        e[0] = 0.0  # ou[0] = 0, ou[i] = ou[i - 1] (1 - DT / 8) + e[i]: a first-order filter
        ou = first_order_filter(1 - DT / 8.0, e)
        prof[ln] = np.maximum(0.5, lane_v[ln] + amp * np.sin(2 * np.pi * t / per + ph) + ou)
    return prof


def initial_state(rng, fl: Fleet, prof: dict, lanes: list, lane_a: int, lane_v: dict, v_a):
    """Speeds and positions at the first step: equilibrium gaps s = s0 + vT + exponential
    slack; each adjacent platoon starts ahead and drifts past the ego at the speed difference."""
    n, ego = len(fl.lane0), fl.ego
    v = np.array([prof[ln][0] for ln in fl.lane0]) * rng.uniform(0.95, 1.05, n)
    y = np.zeros(n)
    for k in range(ego - 1, -1, -1):  # ahead of the ego
        y[k] = (
            y[k + 1] + fl.length[k] + fl.s0[k + 1] + v[k + 1] * fl.T[k + 1] + rng.exponential(6.0)
        )
    for k in range(ego + 1, fl.n_ahead + 1 + fl.n_behind):  # behind
        y[k] = y[k - 1] - fl.length[k - 1] - fl.s0[k] - v[k] * fl.T[k] - rng.exponential(6.0)
    for ln in lanes:
        if ln == lane_a:
            continue
        idx = np.flatnonzero(fl.lane0 == ln)
        y[idx[0]] = rng.uniform(40.0, 110.0) + (v_a - lane_v[ln]) * 25.0
        for j in range(1, len(idx)):
            p, k = idx[j - 1], idx[j]
            y[k] = y[p] - fl.length[p] - fl.s0[k] - v[k] * fl.T[k] - rng.exponential(7.0)
    return y, v


def draw_driver(cfg: SimConfig, rng, lat: Lateral, v_a: float) -> Driver:
    t_int = rng.uniform(18.0, 32.0)
    politeness = rng.uniform(0.0, 0.5)
    b_safe = rng.uniform(1.0, 2.0)
    reaction = rng.random()
    style = (
        "courteous"
        if reaction < cfg.p_courteous
        else ("assertive" if reaction < cfg.p_courteous + cfg.p_assertive else "neutral")
    )
    keep_ref = t_int + rng.uniform(1.0, 9.0) + 0.5 * lat.duration(cfg, v_a)
    return Driver(t_int, politeness, b_safe, style, keep_ref, lat.duration(cfg, v_a),
                   abort_done=not lat.abort)  # fmt: skip


def ego_lateral(cfg, lat: Lateral, d: Driver, kind: str, k: int, x, wander, target_centre):
    """The ego's lateral position at step ``k`` from ``x``, its weaving position: the move once
    started, its drift and a first attempt given up before, a keep's weaving towards a side."""
    tk = k * DT
    if kind != "keep":
        if d.started is not None:
            d.frac = frac = lat.move_at(lat.elapsed(k, d.started), d.duration)
            if cfg.smooth_start:  # continuous position and speed at the move's start
                rest = lat.drift_at(tk - d.t_int) - d.drift_start  # the drift still to come
                x = (
                    d.x_start
                    + (target_centre - d.x_start) * frac
                    + (1.0 - 0.7 * frac) * wander
                    + (1.0 - frac) * rest
                )
            else:
                x = d.x_start + (target_centre - d.x_start) * frac + 0.3 * wander
            if lat.settle_from_move:  # the correction, from a time within the move
                x += lat.settle_at(lat.elapsed(k, d.started) - lat.settle_u * 0.5 * d.duration)
            elif d.crossed is not None:  # the correction after the crossing
                x += lat.settle_at((k - d.crossed) * DT)
        elif tk >= d.t_int:
            x += lat.drift_at(tk - d.t_int)
            if d.abort_start is not None:
                x += lat.abort_at(tk - d.abort_start)
    elif lat.abort and tk >= d.t_int:  # a keep may still weave towards a side and back
        x += lat.abort_at(tk - d.t_int) * (1 if lat.noise > 0 else -1)
    return x
