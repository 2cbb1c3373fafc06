"""A lane-change traffic simulator: the built-in, download-free data set.

Each scenario is a world of up to three lanes (the ego's lane and both adjacent lanes, where the
road has them), every lane populated, simulated at 10 Hz and cut to -10 s .. +10 s around the
instant the ego's front centre crosses the lane marking (201 frames), in the agent-track schema
of :mod:`arnp_pyro.data.schema`. The ego changes to the left, to the right, or keeps its lane
(about the real I-80 shares: 124 left, 41 right, 40 keeps); for a keep, t = 0 is a reference
instant drawn like a crossing time. So the intention is something a model has to infer.

Model
-----
* Longitudinal motion: the Intelligent Driver Model (Treiber, Hennecke & Helbing 2000),
  ``a = a_max [1 - (v/v0)^4 - (s*/s)^2]``, ``s* = s0 + max(0, vT + v dv / (2 sqrt(a_max b)))``,
  with per-driver parameters and Ornstein-Uhlenbeck acceleration noise, one vectorised step for
  every vehicle of every lane. Each lane's head vehicle tracks a lane speed profile with
  stop-and-go oscillations.
* Decision: after the intention time the ego evaluates the gap beside it with a MOBIL-style rule
  (Kesting, Treiber & Helbing 2007): safety (neither the ego nor its new follower brakes harder
  than ``b_safe``, which grows while the driver waits; both gaps above ``s_min``) and incentive
  ``a_e' - a_e + p (a_f' - a_f) > a_th - u(t)`` with an urgency ``u`` growing with time.
* Reactions: a courteous target-lane follower yields once the ego signals, an assertive one
  closes the gap for 5 s; once the ego moves over the follower brakes for it; the ego brakes for
  the tighter of its old and new leaders until it crosses.
* Lateral motion, with the variability real drivers show (calibrated against the real I-80
  changes, see ``tests/test_simulator.py``): a minimum-jerk (quintic) move whose time axis is
  warped (asymmetric profiles: the peak speed early or late), sometimes in two phases with a
  pause between them; a drift towards the marking before the move; durations lognormal and
  shorter at higher speed; aborted attempts (a move towards the target lane and back before the
  real change); where in the target lane the change ends (``final_offset_mean``,
  ``final_offset_sd``); optionally a pace that varies along the move (``progress_rate_sd``: the
  quintic runs on a clock whose rate is log-Ornstein-Uhlenbeck); optionally a second half of the
  move (from the peak lateral speed on) whose length is drawn apart from the first
  (``finish_ratio_sd``); optionally a correction after the crossing, drawn apart from the move
  (``settle_mean``, ``settle_sd``: the ego goes on further, stops shorter, or turns back);
  optionally changes given up part-way (``p_abandon``: the ego stops short of the marking,
  holds, and may go back); optionally a move that starts as the ego is moving
  (``smooth_start``: no jump of lateral speed when the drift hands over to the move); and
  in-lane weaving of every
  driver (a smooth offset: an Ornstein-Uhlenbeck lateral speed, integrated and pulled back to
  the lane centre, its size varying by driver).
* Vehicles: cars and a few trucks (longer, wider, slower to accelerate).
* Regimes: ``i80`` congested (lane speeds about 4-11 m/s, strong oscillations) and ``us101``
  (about 11-18 m/s).
* Optional measurement noise like NGSIM's video tracking: correlated position noise, with
  velocities and accelerations recomputed from the noisy positions by backward differences.

Velocities and accelerations in the output are backward differences (a frame's value uses that
frame and earlier ones only). Everything is deterministic for ``seed``; scenario ``i`` depends
only on ``(seed, i)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from .schema import (
    DT,
    LANE_WIDTH,
    ScenarioFolder,
    ScenarioSet,
    ScenarioWriter,
    causal_diff,
    scenario_row,
)

__all__ = [
    "SimConfig",
    "REGIMES",
    "LANE_WIDTH",
    "simulate",
    "simulate_to",
    "simulate_world",
    "simulate_worlds",
    "World",
    "world_states",
    "world_tracks",
]


@dataclass(frozen=True)
class Regime:
    n_lanes: int
    lane_speed: tuple[float, float]  # uniform range of the origin lane's mean speed (m/s)
    left_gain: tuple[float, float]  # mean, sd of (left lane - own lane) mean speed
    right_gain: tuple[float, float]  # mean, sd of (right lane - own lane) mean speed
    osc_amplitude: tuple[float, float]  # stop-and-go amplitude range (m/s)
    osc_period: tuple[float, float]  # s
    site: str


REGIMES = {
    "i80": Regime(6, (4.5, 9.5), (0.8, 0.8), (-0.2, 0.8), (0.5, 2.5), (25.0, 70.0), "sim-i80"),
    "us101": Regime(
        5, (11.5, 17.0), (0.8, 1.0), (-0.3, 1.0), (0.2, 1.2), (30.0, 90.0), "sim-us101"
    ),
}


@dataclass
class SimConfig:
    """Simulator settings; constructor keywords equal the keys of a saved config."""

    n_scenarios: int = 200
    seed: int = 0
    regime: str = "i80"
    keep_fraction: float = 40 / 205  # the real I-80 set: 40 keeps beside 165 changes
    left_fraction: float = 0.75  # of the changes: 124 left, 41 right in the real I-80 set
    noise: bool = False  # NGSIM-like measurement noise
    noise_x_sd: float = 0.08  # m
    noise_y_sd: float = 0.25  # m
    lc_duration_median: float = 8.0  # s, duration of the quintic move at 7.5 m/s
    lc_duration_sigma: float = 0.42  # lognormal sigma
    duration_speed_exponent: float = -0.25  # duration ~ (speed / 7.5 m/s) ** exponent
    asymmetry_sigma: float = 0.25  # lognormal sigma of the time-warp exponent of the profile
    p_two_phase: float = 0.2  # the move pauses part-way
    p_abort: float = 0.1  # an aborted attempt (towards the target lane and back) comes first
    drift_max: float = 0.6  # m, largest drift towards the marking before the move
    final_offset_sd: float = 0.15  # m, where in the target lane the move ends (off its centre)
    final_offset_mean: float = 0.0  # m past the target lane's centre, along the change (< 0: short)
    # the change's pace varies along the way: its clock runs at exp(u - sd^2 / 2) times real time,
    # u an Ornstein-Uhlenbeck process with this stationary s.d. and correlation time (0: one
    # smooth profile). Meant to keep a history from fixing the rest of the move; measured, the
    # history still reads the pace (README, "What the history leaves unexplained")
    progress_rate_sd: float = 0.0
    progress_rate_tau_s: float = 1.5
    # the move's second half (from its peak lateral speed to the end) lasts its unvaried length
    # times exp(sd * N(0, 1)), drawn apart from everything else, so the first half does not fix
    # the second (0: one profile). Clipped to 0.85-1.33 (plain quintic) where the finish would
    # speed up again or overshoot, so it adds little: measured in the README ("two halves")
    finish_ratio_sd: float = 0.0
    # a correction after the crossing: from the instant the ego crosses the marking, its lateral
    # position moves by N(settle_mean, settle_sd) m along the change (< 0: back towards the
    # origin lane) over a minimum-jerk profile of settle_min_s..settle_max_s seconds, drawn
    # apart from everything else, so the history up to the crossing cannot tell it (0: the
    # move ends where it was aimed from its start). Real changes keep moving after the
    # crossing in ways their start does not fix (``stats.after_crossing_motion``)
    settle_mean: float = 0.0
    settle_sd: float = 0.0
    settle_min_s: float = 2.0
    settle_max_s: float = 5.0
    # when the correction starts: "crossing" (the instant the ego crosses the marking) or
    # "move" (at a time drawn uniformly over the first half of the move, so that it can act
    # before the crossing, and move the crossing itself)
    settle_start: str = "crossing"
    # the move starts where and as the ego is moving: its drift goes on, fading as the move
    # takes over, and its weaving fades from full to 0.3 of itself over the move. False: the
    # earlier simulator, where at the move's start the ego stops drifting at once and its
    # weaving offset is counted 1.3 times, a jump of lateral speed (an acceleration spike of up
    # to several m/s^2 that no real I-80 track shows: ``stats.samples``'s peak lateral
    # acceleration). Off by default so the simulated tables made before it stay reproducible
    smooth_start: bool = False
    # a change given up part-way (drawn apart from everything else): the ego moves
    # abandon_min..abandon_max of the way to the target lane's centre, holds for 0.5-3 s, and
    # goes back to where it started with probability abandon_p_back (else it stays there, astride
    # or short of the marking). Its t = 0 is the instant it is half-way to where it stops, in
    # place of the crossing, and it keeps its lane for the traffic around it. Real I-80 files
    # label such sequences lane changes: 16 of their 165 move under half a lane
    p_abandon: float = 0.0
    abandon_min: float = 0.25
    abandon_max: float = 0.5
    abandon_p_back: float = 0.5
    # m/s, in-lane weaving (OU lateral speed) of the median driver: real I-80 lane keeps have a
    # lateral-velocity s.d. of 0.026 m/s, matched by 0.02 (0.06 gave 0.079)
    weave_sd_median: float = 0.02
    weave_sd_sigma: float = 0.5  # lognormal spread of the weaving size across drivers
    truck_fraction: float = 0.06
    p_courteous: float = 0.5
    p_assertive: float = 0.25
    p_no_front: float = 0.05
    p_no_following: float = 0.05
    vehicles_per_lane: int = 11  # side lanes; the ego's lane has up to 3 ahead and 3 behind
    before_s: float = 10.0
    after_s: float = 10.0
    sim_seconds: float = 70.0

    def __post_init__(self):
        if self.regime not in REGIMES:
            raise ValueError(f"regime must be one of {sorted(REGIMES)}, got {self.regime!r}")
        if self.n_scenarios < 1:
            raise ValueError(f"n_scenarios must be >= 1, got {self.n_scenarios}")
        for name in ("left_fraction", "keep_fraction", "p_two_phase", "p_abort", "p_abandon",
                     "abandon_p_back"):  # fmt: skip
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if not 0 <= self.progress_rate_sd <= 2.0:
            raise ValueError(f"progress_rate_sd must be in [0, 2], got {self.progress_rate_sd}")
        if not 0 <= self.finish_ratio_sd <= 1.0:
            raise ValueError(f"finish_ratio_sd must be in [0, 1], got {self.finish_ratio_sd}")
        if not abs(self.settle_mean) <= LANE_WIDTH or not 0 <= self.settle_sd <= LANE_WIDTH:
            raise ValueError(
                f"settle_mean must be in [-{LANE_WIDTH}, {LANE_WIDTH}] m and settle_sd in "
                f"[0, {LANE_WIDTH}] m, got {self.settle_mean} and {self.settle_sd}"
            )
        if self.settle_start not in ("crossing", "move"):
            raise ValueError(
                f"settle_start must be 'crossing' or 'move', got {self.settle_start!r}"
            )
        if not 0 < self.settle_min_s <= self.settle_max_s:
            raise ValueError(
                "settle_min_s and settle_max_s must satisfy 0 < settle_min_s <= settle_max_s, "
                f"got {self.settle_min_s} and {self.settle_max_s}"
            )
        if not 0 < self.abandon_min <= self.abandon_max < 1:
            raise ValueError(
                "abandon_min and abandon_max must satisfy 0 < abandon_min <= abandon_max < 1, "
                f"got {self.abandon_min} and {self.abandon_max}"
            )
        if not self.progress_rate_tau_s > 0:
            raise ValueError(f"progress_rate_tau_s must be > 0, got {self.progress_rate_tau_s}")
        if not abs(self.final_offset_mean) <= 0.5 * LANE_WIDTH:
            raise ValueError(
                f"final_offset_mean must be in [-{0.5 * LANE_WIDTH}, {0.5 * LANE_WIDTH}] m, "
                f"got {self.final_offset_mean}"
            )
        if not 0 <= self.final_offset_sd <= 0.5 * LANE_WIDTH:
            raise ValueError(
                f"final_offset_sd must be in [0, {0.5 * LANE_WIDTH}] m, got {self.final_offset_sd}"
            )
        if self.vehicles_per_lane < 1:
            raise ValueError(f"vehicles_per_lane must be >= 1, got {self.vehicles_per_lane}")


@dataclass
class World:
    """Every simulated vehicle of one scenario, over the whole simulation."""

    y: np.ndarray  # [steps, n] front-centre longitudinal position
    v: np.ndarray  # [steps, n]
    a: np.ndarray  # [steps, n]
    x: np.ndarray  # [steps, n] front-centre lateral position
    length: np.ndarray  # [n]
    width: np.ndarray  # [n]
    kind: str  # left, right, keep
    lane_a: int  # origin lane
    lane_b: int  # target lane (= lane_a for a keep)
    n_lanes: int
    ego: int
    crossing_step: int  # the crossing, or the reference instant of a keep
    start_step: int | None
    duration: float
    info: dict

    def lane_ids(self) -> np.ndarray:
        return (np.floor(self.x / LANE_WIDTH) + 1).astype(np.int64)


def _idm(v, v0, T, s0, amax, b, gap, dv, pow_square: bool = False):
    """The IDM acceleration. ``pow_square``: the gap term squared by libm's ``pow``, as the gap
    acceptance has always squared it (in Python floats, where ``x ** 2`` is ``pow(x, 2.0)``;
    it differs from ``x * x`` in the last bit of about one value in 1200), so that the simulated
    worlds stay what they were; an exponent of the gaps' shape (arrays of one dimension or
    more: numpy squares 0-d ones as ``x * x`` too) keeps numpy from its ``x * x`` shortcut."""
    s_star = s0 + np.maximum(0.0, v * T + v * dv / (2.0 * np.sqrt(amax * b)))
    r = s_star / np.maximum(gap, 0.1)
    square = np.power(r, np.full(np.shape(r), 2.0)) if pow_square else r**2
    return amax * (1.0 - (v / np.maximum(v0, 0.1)) ** 4 - square)


_POWERS = np.array([4.0, 2.0])


def _idm1(v, v0, T, s0, amax, b, gap, dv) -> float:
    """:func:`_idm` of one vehicle in Python floats, without numpy's per-call cost on scalars
    (the reference's rule, :func:`_gap_acceptance`), the same IEEE operations as
    ``_idm(..., pow_square=True)``: both powers by numpy's ``pow``, as the batch takes them."""
    v, v0, T, s0, amax, b, gap, dv = map(float, (v, v0, T, s0, amax, b, gap, dv))
    s_star = s0 + max(0.0, v * T + v * dv / (2.0 * math.sqrt(amax * b)))
    p4, p2 = np.power((v / max(v0, 0.1), s_star / max(gap, 0.1)), _POWERS).tolist()
    return amax * (1.0 - p4 - p2)


def _quintic(tau):
    tau = min(max(float(tau), 0.0), 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


class _Lateral:
    """The ego's lateral manoeuvre: drift, optional aborted attempt, (two-phase) change."""

    def __init__(self, cfg: SimConfig, rng, direction: int):
        self.dir = direction  # -1 left, +1 right, 0 keep
        self.warp = float(np.exp(cfg.asymmetry_sigma * rng.normal()))
        self.two_phase = bool(rng.random() < cfg.p_two_phase)
        self.first = rng.uniform(0.3, 0.65)
        self.pause = rng.uniform(0.5, 2.0)
        self.abort = bool(rng.random() < cfg.p_abort)
        self.abort_amp = rng.uniform(0.4, 1.1)
        self.abort_len = rng.uniform(2.5, 4.5)
        self.drift = rng.uniform(0.0, cfg.drift_max)
        self.drift_len = rng.uniform(2.0, 5.0)
        self.noise = rng.normal()
        self.final_offset = rng.normal(0.0, cfg.final_offset_sd)
        self.clock = None  # [steps] the change's own clock (s), where its pace varies
        self.finish_ratio = None  # the second half's length over its unvaried one, unclipped
        self._finish: tuple | None = None  # (duration, t1, d2, coefficients) of the last move
        self.settle = 0.0  # m along the change, the correction after the crossing
        self.settle_len = 1.0  # s
        self.settle_from_move = False  # the correction starts during the move, not at the crossing
        self.settle_u = 0.0  # where in the first half of the move it starts (0-1)
        self.abandon = False  # the change is given up part-way (vary_abandon)
        self.abandon_frac = 1.0  # of the way to the target, where it stops
        self.abandon_hold = 0.0  # s held there
        self.abandon_back = False  # then back to where it started
        self.abandon_back_len = 3.0  # s, the way back

    def vary_abandon(self, cfg: SimConfig, rng) -> None:
        """Draw whether and how the change is given up (:attr:`SimConfig.p_abandon`) from its
        own ``rng``, so that every other draw of the scenario stays what it is without it."""
        if cfg.p_abandon <= 0:
            return
        self.abandon = bool(rng.random() < cfg.p_abandon)
        self.abandon_frac = float(rng.uniform(cfg.abandon_min, cfg.abandon_max))
        self.abandon_hold = float(rng.uniform(0.5, 3.0))
        self.abandon_back = bool(rng.random() < cfg.abandon_p_back)
        self.abandon_back_len = float(rng.uniform(2.0, 4.0))

    def vary_pace(self, cfg: SimConfig, rng, steps: int) -> None:
        """Draw the change's clock (:attr:`SimConfig.progress_rate_sd`) from its own ``rng``, so
        that every other draw of the scenario stays what it is without it."""
        if cfg.progress_rate_sd <= 0:
            return
        a = np.exp(-DT / cfg.progress_rate_tau_s)
        e = rng.normal(size=steps) * np.sqrt(1 - a * a)
        e[0] = rng.normal()  # u[0], then u[i] = a u[i - 1] + e[i]: a first-order filter
        u = lfilter([1.0], [1.0, -a], e)
        sd = cfg.progress_rate_sd
        rate = np.exp(sd * u - 0.5 * sd * sd)  # mean 1: the median duration stays the same
        self.clock = np.concatenate([[0.0], np.cumsum(rate[:-1]) * DT])  # [steps]

    def vary_finish(self, cfg: SimConfig, rng) -> None:
        """Draw the second half's length (:attr:`SimConfig.finish_ratio_sd`) from its own
        ``rng``, so that every other draw of the scenario stays what it is without it."""
        if cfg.finish_ratio_sd > 0:
            self.finish_ratio = float(np.exp(cfg.finish_ratio_sd * rng.normal()))

    def vary_settle(self, cfg: SimConfig, rng) -> None:
        """Draw the correction after the crossing (:attr:`SimConfig.settle_sd`) from its own
        ``rng``, so that every other draw of the scenario stays what it is without it."""
        if cfg.settle_sd > 0 or cfg.settle_mean != 0:
            self.settle = float(cfg.settle_mean + cfg.settle_sd * rng.normal())
            self.settle_len = float(rng.uniform(cfg.settle_min_s, cfg.settle_max_s))
            self.settle_u = float(rng.random())
        self.settle_from_move = cfg.settle_start == "move"

    def settle_at(self, t_since_start: float) -> float:
        """Lateral offset (m, signed) of the correction ``t_since_start`` s after its start
        (the crossing, or a time within the move): zero with zero speed and acceleration at its
        start, so the move stays smooth there."""
        if self.settle == 0.0 or t_since_start <= 0:
            return 0.0
        return self.dir * self.settle * float(_quintic(t_since_start / self.settle_len))

    def finish(self, duration: float) -> tuple[float, float, np.ndarray]:
        """The move's second half: ``(t1, d2, c)``, from its peak speed at ``t1`` seconds over
        ``d2`` seconds, the fraction ``0.5 + 0.5 * p((t - t1) / d2)`` with ``p`` the quintic of
        coefficients ``c`` (powers 0-5) that meets the first half's speed and acceleration at
        ``t1`` and stops (zero speed and acceleration) at 1."""
        if self._finish is not None and self._finish[0] == duration:
            return self._finish[1:]
        w = self.warp
        t1 = duration * 0.5 ** (1.0 / w)  # the warped quintic's half-way point, its peak speed
        tau1 = t1 / duration
        v1 = 1.875 * w * tau1 ** (w - 1.0) / duration  # fraction / s at t1
        a1 = 1.875 * w * (w - 1.0) * tau1 ** (w - 2.0) / duration**2  # fraction / s^2 (q''=0)
        rest = duration - t1  # the unvaried second half
        # c = the finish's start speed in units of its mean speed (the plain quintic's second
        # half: 1.875). Below 1.6 the finish speeds up again before it slows (at 1.2 its peak is
        # 24 % above the start), above 2.5 it overshoots the end: so a finish is at most 15 %
        # shorter and 33 % longer than unvaried
        c0 = v1 * rest / 0.5
        r = float(np.clip(self.finish_ratio, 1.6 / c0, 2.5 / c0))
        d2 = rest * r
        c, e = v1 * d2 / 0.5, a1 * d2 * d2 / 0.5
        a345 = np.linalg.solve(
            np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]]),
            np.array([1.0 - c - 0.5 * e, -c - e, -e]),
        )
        coef = np.concatenate([[0.0, c, 0.5 * e], a345])
        self._finish = (duration, t1, d2, coef)
        return t1, d2, coef

    def total(self, duration: float) -> float:
        """Seconds from the move's start to its end (the drawn ``duration`` unless the second
        half varies, or the change is given up)."""
        if self.abandon:
            d1 = duration * np.sqrt(self.abandon_frac)
            return d1 + (self.abandon_hold + self.abandon_back_len if self.abandon_back else 0.0)
        if self.finish_ratio is None or self.two_phase:
            return duration
        t1, d2, _ = self.finish(duration)
        return t1 + d2

    def elapsed(self, k: int, start: int) -> float:
        """Seconds of the change's clock from step ``start`` to step ``k``."""
        if self.clock is None:
            return k * DT - start * DT
        return float(self.clock[k] - self.clock[start])

    def duration(self, cfg: SimConfig, speed: float) -> float:
        d = cfg.lc_duration_median * (max(speed, 1.0) / 7.5) ** cfg.duration_speed_exponent
        return min(max(float(d * np.exp(cfg.lc_duration_sigma * self.noise)), 3.0), 20.0)

    def drift_at(self, t_since_intention: float) -> float:
        return self.dir * self.drift * float(_quintic(t_since_intention / self.drift_len))

    def abort_at(self, t_since: float) -> float:
        if not 0 <= t_since <= self.abort_len:
            return 0.0
        return self.dir * self.abort_amp * float(np.sin(np.pi * t_since / self.abort_len) ** 2)

    def move_at(self, t_since: float, duration: float) -> float:
        """Fraction of the change done ``t_since`` seconds after its start."""
        if self.abandon:  # part of the way, in the time that part takes of a whole move, held
            a, t = self.abandon_frac, max(t_since, 0.0)
            d1 = duration * np.sqrt(a)  # the peak acceleration of the whole move's
            out = a * _quintic((t / d1) ** self.warp)
            if self.abandon_back:
                out -= a * _quintic((t - d1 - self.abandon_hold) / self.abandon_back_len)
            return float(out)
        if not self.two_phase:
            if self.finish_ratio is not None:
                t1, d2, coef = self.finish(duration)
                if t_since > t1:
                    u = min((t_since - t1) / d2, 1.0)
                    return float(0.5 + 0.5 * np.polyval(coef[::-1], u))
            return float(_quintic((max(t_since, 0.0) / duration) ** self.warp))
        d1, d2 = self.first * duration, (1 - self.first) * duration
        p1 = _quintic((max(t_since, 0.0) / d1) ** self.warp)
        p2 = _quintic(max(t_since - d1 - self.pause, 0.0) / d2)
        return float(self.first * p1 + (1 - self.first) * p2)


def _choose_kind(cfg: SimConfig, rng, n_lanes: int) -> tuple[str, int, int]:
    u = rng.random()
    if u < cfg.keep_fraction:
        lane_a = int(rng.integers(1, n_lanes + 1))
        return "keep", lane_a, lane_a
    if rng.random() < cfg.left_fraction:
        lane_a = int(rng.integers(2, n_lanes + 1))
        return "left", lane_a, lane_a - 1
    lane_a = int(rng.integers(1, n_lanes))
    return "right", lane_a, lane_a + 1


@dataclass
class _Fleet:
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
        return _idm1(v[i], self.v0[i], T, s0, self.amax[i], self.bcomf[i], gap, dv)


@dataclass
class _Driver:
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


def _draw_fleet(cfg: SimConfig, rng, lane_a: int, lanes: list, lane_v: dict) -> _Fleet:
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
    T = rng.uniform(1.0, 1.9, n) * np.where(truck, 1.3, 1.0)
    s0 = rng.uniform(1.5, 3.0, n)
    amax = rng.uniform(0.8, 1.6, n) * np.where(truck, 0.6, 1.0)
    bcomf = rng.uniform(1.5, 2.5, n)
    v_mean = np.array([lane_v[ln] for ln in lane0])
    v0 = v_mean * rng.uniform(1.25, 1.6, n) + 2.0
    weave = cfg.weave_sd_median * np.exp(cfg.weave_sd_sigma * rng.normal(size=n))
    return _Fleet(lane0, ego, n_ahead, n_behind, truck, length, width, T, s0, amax, bcomf, v0,
                  weave)  # fmt: skip


def _lane_profiles(rng, reg, lanes: list, lane_v: dict, steps: int) -> dict:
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
        ou = lfilter([1.0], [1.0, -(1 - DT / 8.0)], e)
        prof[ln] = np.maximum(0.5, lane_v[ln] + amp * np.sin(2 * np.pi * t / per + ph) + ou)
    return prof


def _initial_state(rng, fl: _Fleet, prof: dict, lanes: list, lane_a: int, lane_v: dict, v_a):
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


def _draw_driver(cfg: SimConfig, rng, lat: _Lateral, v_a: float) -> _Driver:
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
    return _Driver(t_int, politeness, b_safe, style, keep_ref, lat.duration(cfg, v_a),
                   abort_done=not lat.abort)  # fmt: skip


def _ego_lateral(cfg, lat: _Lateral, d: _Driver, kind: str, k: int, x, wander, target_centre):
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


class _Lanes(NamedTuple):
    """Who follows whom in the lanes (one ``np.lexsort((-y, key))`` order), with the IDM
    parameters gathered for it: what a step of :func:`_lane_accelerations` needs besides the
    positions and speeds (the same while no vehicle overtakes or changes lane)."""

    fo: np.ndarray  # [F] the vehicles behind a leader
    ld: np.ndarray  # [F] their leaders
    idm: tuple  # v0, T, s0, amax, bcomf of fo
    lead_length: np.ndarray  # [F]
    heads: np.ndarray  # [H] each lane's first vehicle
    head_key: np.ndarray  # [H] its lane
    head_amax: np.ndarray  # [H]


def _lanes(key, fl, order) -> _Lanes:
    """The :class:`_Lanes` of ``order`` (``key`` [n] each vehicle's lane, ``fl`` the IDM
    parameters [n])."""
    lo = key[order]
    has_leader = np.concatenate(([False], lo[1:] == lo[:-1]))
    lead_of = np.concatenate((order[:1], order[:-1]))
    fo, ld, heads = order[has_leader], lead_of[has_leader], order[~has_leader]
    idm = (fl.v0[fo], fl.T[fo], fl.s0[fo], fl.amax[fo], fl.bcomf[fo])
    return _Lanes(fo, ld, idm, fl.length[ld], heads, key[heads], fl.amax[heads])


def _lane_accelerations(key, fl, y, v, prof, k, lanes=None) -> np.ndarray:
    """IDM for every vehicle behind its lane's leader; a lane's head tracks the lane's speed.

    ``key`` [n] is each vehicle's lane (in a batch of worlds one integer of world and lane),
    ``prof`` [keys, steps] the head speed of each at step ``k`` (an int, or [n]: each vehicle's
    world's step); ``fl`` holds the IDM parameters [n]; ``lanes`` is the :class:`_Lanes` of
    ``np.lexsort((-y, key))``, where known."""
    if lanes is None:
        lanes = _lanes(key, fl, np.lexsort((-y, key)))
    fo, ld, heads = lanes.fo, lanes.ld, lanes.heads
    a = np.empty(len(y))
    a[fo] = _idm(v[fo], *lanes.idm, y[ld] - lanes.lead_length - y[fo], v[fo] - v[ld])
    # np.minimum(np.maximum(.)) is np.clip without its per-call overhead (same values)
    kh = k if np.ndim(k) == 0 else k[heads]
    a[heads] = np.minimum(np.maximum((prof[lanes.head_key, kh] - v[heads]) / 1.5, -3.0),
                          lanes.head_amax)  # fmt: skip
    return a


def _gaps_to_ego(fl: _Fleet, y, v, members):
    """(leader, gap, dv) ahead of and (follower, gap) behind the ego among ``members``."""
    ego = fl.ego
    yy = y[members]
    ahead, behind = members[yy > y[ego]], members[yy < y[ego]]
    if len(ahead):
        j = ahead[np.argmin(y[ahead])]
        lead = (j, y[j] - fl.length[j] - y[ego], v[ego] - v[j])
    else:
        lead = (-1, np.inf, 0.0)
    if len(behind):
        f = behind[np.argmax(y[behind])]
        foll = (f, y[ego] - fl.length[ego] - y[f])
    else:
        foll = (-1, np.inf)
    return lead, foll


def _target_lane_follower(fl: _Fleet, d: _Driver, a, y, v, in_target, f, gap_f, tk) -> None:
    """How the target lane's follower reacts to the ego: it brakes for a started move, a
    courteous one opens a gap, an assertive one closes it for a while."""
    dv = v[f] - v[fl.ego]
    if d.started is not None:
        a[f] = min(a[f], fl.idm(f, v, gap_f, dv))
    elif d.style == "courteous":
        a[f] = min(a[f], fl.idm(f, v, gap_f, dv, T=0.5 * fl.T[f], s0=0.5 * fl.s0[f]))
    elif d.style == "assertive" and tk < d.t_int + 5.0:
        members = np.flatnonzero(in_target)
        ahead = members[y[members] > y[f]]
        if len(ahead):
            j = ahead[np.argmin(y[ahead])]
            a[f] = fl.idm(f, v, y[j] - fl.length[j] - y[f], v[f] - v[j], T=0.6 * fl.T[f])


def _gap_acceptance(
    cfg, lat, fl: _Fleet, d: _Driver, a, y, v, in_target, k, x_ego, wander_ego, gaps=None
):
    """MOBIL-style: the ego starts its move when the target gap is safe and the incentive beats
    a threshold that falls with the time since its intention; a first attempt may be given up.
    ``gaps``: :func:`_gaps_to_ego` of the target lane where it is known already.

    One world in Python scalars: the reference's rule (:func:`simulate_world`), written apart
    from the batch's :class:`_Drivers` so that each checks the other."""
    tk, ego = k * DT, fl.ego
    (lj, lgap, ldv), (f, gap_f) = gaps or _gaps_to_ego(fl, y, v, np.flatnonzero(in_target))
    if f >= 0:
        _target_lane_follower(fl, d, a, y, v, in_target, f, gap_f, tk)
    a_new = fl.idm(ego, v, lgap, ldv) if lj >= 0 else fl.amax[ego]
    if d.started is not None:
        a[ego] = min(a[ego], a_new)  # brakes for the tighter of old and new leader
        return
    if f >= 0:
        a_f_new, a_f_old = fl.idm(f, v, gap_f, v[f] - v[ego]), a[f]
    else:
        a_f_new = a_f_old = 0.0
    b_eff = d.b_safe + 0.1 * (tk - d.t_int)
    safe = lgap > d.s_min and gap_f > d.s_min and a_f_new > -b_eff and a_new > -b_eff
    incentive = a_new - a[ego] + d.politeness * (a_f_new - a_f_old)
    wants = safe and incentive > d.a_th - d.urgency_rate * (tk - d.t_int)
    if wants and not d.abort_done and d.abort_start is None:
        d.abort_start = tk  # a first attempt that the driver gives up
    elif d.abort_start is not None and not d.abort_done:
        d.abort_done = tk > d.abort_start + lat.abort_len + 1.0
    elif wants:
        d.started = k
        d.x_start = x_ego
        if cfg.smooth_start:  # the move's own part starts without the weaving
            d.x_start -= wander_ego
            d.drift_start = lat.drift_at(tk - d.t_int)
        d.duration = lat.duration(cfg, v[ego])


_STYLES = ("neutral", "courteous", "assertive")


class _Drivers:
    """The egos of several worlds deciding at once (MOBIL-style gap acceptance, and the target
    lane's follower reacting): their :class:`_Driver` s' parameters and state in arrays over
    worlds [W], every change of state written back to the driver as it happens. The rule of
    :func:`_gap_acceptance`, which the one-world reference keeps, so that a test of the
    batched worlds against the reference checks the one against the other.

    ``ats`` are the worlds' attempts, ``off`` [W + 1] where each world's vehicles start in the
    arrays of vehicles that :meth:`decide` is given."""

    def __init__(self, ats: list, off: np.ndarray):
        self.ats = ats
        ds = [at.d for at in ats]

        def col(f, dtype=float):
            return np.array([f(d) for d in ds], dtype=dtype)

        self.ego = np.asarray(off[:-1]) + np.array([at.fl.ego for at in ats])  # [W] global
        self.change = np.array([at.kind != "keep" for at in ats])
        self.t_int, self.politeness = col(lambda d: d.t_int), col(lambda d: d.politeness)
        self.b_safe, self.a_th = col(lambda d: d.b_safe), col(lambda d: d.a_th)
        self.urgency, self.s_min = col(lambda d: d.urgency_rate), col(lambda d: d.s_min)
        self.style = col(lambda d: _STYLES.index(d.style), int)
        self.abort_len = np.array([at.lat.abort_len for at in ats])
        # the state: -1 / nan for None
        self.started = col(lambda d: -1 if d.started is None else d.started, int)
        self.crossed = col(lambda d: -1 if d.crossed is None else d.crossed, int)
        self.abort_start = col(lambda d: np.nan if d.abort_start is None else d.abort_start)
        self.abort_done = col(lambda d: d.abort_done, bool)

    def deciding(self, k) -> np.ndarray:
        """[W] whether each ego weighs the target lane's gap at its step ``k`` [W] (from its
        intention on, until it crosses)."""
        return self.change & (self.crossed < 0) & (k * DT >= self.t_int)

    def decide(self, ws, k, a, y, v, xk, wander, gaps, fl) -> None:
        """The gap acceptance of the worlds ``ws`` [D] at their steps ``k`` [D], into the
        accelerations ``a`` [N] (the follower's reaction, the ego's braking for its new leader)
        and into the drivers' state. ``gaps``: (leader, gap, dv, follower, gap) [D] each, the
        ego's in its target lane (-1 where there is none), and the follower's leader there;
        ``fl`` the IDM parameters [N]."""
        lj, lgap, ldv, f, gap_f, jf = gaps
        e, tk, t_int = self.ego[ws], k * DT, self.t_int[ws]
        started, has_f = self.started[ws] >= 0, f >= 0
        fs = np.where(has_f, f, e)  # [D] a real index where there is no follower (masked)
        dvf = v[fs] - v[e]
        style = self.style[ws]

        def idm(i, gap, dv, T, s0):
            return _idm(v[i], fl.v0[i], T, s0, fl.amax[i], fl.bcomf[i], gap, dv, pow_square=True)

        # --- the target lane's follower: it brakes for a started move, a courteous one opens
        # a gap, an assertive one closes it for 5 s
        a_f = idm(fs, gap_f, dvf, fl.T[fs], fl.s0[fs])  # [D] its IDM behind the ego
        brake = has_f & started
        yields = has_f & ~started & (style == 1)
        if yields.any():
            i = fs[yields]
            a[i] = np.minimum(a[i], idm(i, gap_f[yields], dvf[yields], 0.5 * fl.T[i],
                                        0.5 * fl.s0[i]))  # fmt: skip
        a[fs[brake]] = np.minimum(a[fs[brake]], a_f[brake])
        closes = has_f & ~started & (style == 2) & (tk < t_int + 5.0) & (jf >= 0)
        if closes.any():
            i, j = fs[closes], jf[closes]
            a[i] = idm(i, y[j] - fl.length[j] - y[i], v[i] - v[j], 0.6 * fl.T[i], fl.s0[i])
        # --- the ego: it brakes for the tighter of its old and new leaders once it moves
        a_new = np.where(lj >= 0, idm(e, lgap, ldv, fl.T[e], fl.s0[e]), fl.amax[e])
        a[e[started]] = np.minimum(a[e[started]], a_new[started])
        # --- safety and incentive (the threshold falls with the time since the intention)
        a_f_new, a_f_old = np.where(has_f, a_f, 0.0), np.where(has_f, a[fs], 0.0)
        b_eff = self.b_safe[ws] + 0.1 * (tk - t_int)
        safe = (lgap > self.s_min[ws]) & (gap_f > self.s_min[ws]) & (a_f_new > -b_eff)
        safe &= a_new > -b_eff
        incentive = a_new - a[e] + self.politeness[ws] * (a_f_new - a_f_old)
        wants = ~started & safe & (incentive > self.a_th[ws] - self.urgency[ws] * (tk - t_int))
        # --- a first attempt given up, its end, or the move's start
        pending = ~np.isnan(self.abort_start[ws]) & ~self.abort_done[ws]
        gives_up = wants & ~self.abort_done[ws] & np.isnan(self.abort_start[ws])
        ends = ~started & ~gives_up & pending
        ends &= tk > self.abort_start[ws] + self.abort_len[ws] + 1.0
        starts = wants & ~gives_up & ~pending
        for d in np.flatnonzero(gives_up | ends | starts).tolist():
            self._event(int(ws[d]), int(k[d]), bool(starts[d]), bool(ends[d]), xk, wander, v)

    def _event(self, w: int, k: int, starts: bool, ends: bool, xk, wander, v) -> None:
        """A change of world ``w``'s driver at step ``k``: its given-up attempt starts or ends,
        or its move starts."""
        at, tk = self.ats[w], k * DT
        d, ego = at.d, self.ego[w]
        if ends:
            d.abort_done = self.abort_done[w] = True
        elif not starts:
            d.abort_start = self.abort_start[w] = tk  # a first attempt that is given up
        else:
            d.started = self.started[w] = k
            d.x_start = xk[ego]
            if at.cfg.smooth_start:  # the move's own part starts without the weaving
                d.x_start -= wander[ego]
                d.drift_start = at.lat.drift_at(tk - d.t_int)
            d.duration = at.lat.duration(at.cfg, v[ego])


def _crossed_now(lat, d: _Driver, x_ego: float, lane_a: int, lane_b: int, marking: float) -> bool:
    if lat.abandon:  # t = 0 half-way to where it stops; it keeps its lane
        return d.frac >= 0.5 * lat.abandon_frac
    return (lane_b < lane_a and x_ego < marking) or (lane_b > lane_a and x_ego >= marking)


@dataclass
class _Attempt:
    """One attempt at a scenario, every draw made up front, and its state while it runs
    (mutated step by step: by :func:`simulate_world`, or by a :class:`_Batch` beside others)."""

    cfg: SimConfig
    index: int
    attempt: int
    kind: str
    lane_a: int
    lane_b: int
    n_lanes: int
    fl: _Fleet
    prof_arr: np.ndarray  # [n_lanes + 2, steps] each lane's head speed (row 0 and unused: 0)
    lat: _Lateral
    d: _Driver
    xi_e: np.ndarray  # [steps, n] acceleration noise increments
    w_e: np.ndarray  # [steps, n] weaving noise increments
    y: np.ndarray  # [n] the state at the current step
    v: np.ndarray
    centre: np.ndarray  # [n] each vehicle's lane centre
    marking: float
    target_centre: float
    in_target: np.ndarray  # [n] in the target lane
    xs: np.ndarray  # [steps, n] the record
    ys: np.ndarray
    vs: np.ndarray
    acc: np.ndarray
    end: int  # one past the last simulated step
    xi: np.ndarray = None  # [n] acceleration noise (OU)
    wander: np.ndarray = None  # [n] in-lane weaving offset
    wander_v: np.ndarray = None  # [n] its speed
    lane_now: np.ndarray = None  # [n] each vehicle's lane now
    rejected: bool = False
    done: bool = False  # stopped: its window complete, or rejected
    k: int = 0  # the next step to simulate

    def __post_init__(self):
        n = len(self.fl.lane0)
        self.xi, self.wander, self.wander_v = np.zeros(n), np.zeros(n), np.zeros(n)
        self.lane_now = self.fl.lane0.copy()
        # the first step at which the ego's own motion differs from its weaving: its intention
        # (a change's drift, or a keep's weaving towards a side); never for a plain keep
        self.acts_from = self.steps
        if self.kind != "keep" or self.lat.abort:
            k = max(0, int(self.d.t_int / DT) - 1)
            while k * DT < self.d.t_int:  # the same test as the step's own (tk >= t_int)
                k += 1
            self.acts_from = k

    @property
    def steps(self) -> int:
        return self.xi_e.shape[0]

    @property
    def known(self) -> int | None:
        """The step of t = 0 once it is known: a keep's reference instant, or the crossing."""
        return int(round(self.d.keep_ref / DT)) if self.kind == "keep" else self.d.crossed

    def stops_before(self, k: int, window_only: bool, after: int) -> bool:
        """Whether step ``k`` is past the attempt's end: its window complete (``window_only``),
        or no crossing can fit in the window any more (then it is rejected)."""
        known = self.known
        if known is not None and window_only and k > known + after:
            self.end, self.done = k, True  # the window is complete
        elif self.kind != "keep" and self.d.crossed is None and k + after >= self.steps:
            # a crossing from now on would leave the window past the end
            self.rejected = self.done = True
        return self.done

    def stops_from(self, window_only: bool, after: int) -> int:
        """The first step at which :meth:`stops_before` holds, as things stand (it moves only
        when the ego crosses)."""
        out, known = self.steps + 1, self.known
        if known is not None and window_only:
            out = known + after + 1
        if self.kind != "keep" and self.d.crossed is None:
            out = min(out, self.steps - after)
        return out

    def ego_step(self, k: int, xk, wander, lane_now) -> bool:
        """The ego's lateral position at step ``k`` into ``xk``, and its crossing (``xk``,
        ``wander`` and ``lane_now`` are this world's vehicles); whether it crossed now."""
        d, ego = self.d, self.fl.ego
        xk[ego] = _ego_lateral(self.cfg, self.lat, d, self.kind, k, xk[ego], wander[ego],
                               self.target_centre)  # fmt: skip
        if d.crossed is None and d.started is not None:
            if _crossed_now(self.lat, d, xk[ego], self.lane_a, self.lane_b, self.marking):
                d.crossed = k
                if not self.lat.abandon:
                    lane_now[ego] = self.lane_b
                return True
        return False

    def deciding(self, k: int) -> bool:
        """Whether the ego weighs the target lane's gap at step ``k`` (from its intention on,
        until it crosses)."""
        return self.kind != "keep" and self.d.crossed is None and k * DT >= self.d.t_int

    def decide(self, k: int, a, y, v, xk, wander) -> None:
        """The ego's gap acceptance and the target lane's reaction at step ``k`` (into ``a``),
        by the reference's rule (:func:`_gap_acceptance`)."""
        if self.deciding(k):
            ego = self.fl.ego
            _gap_acceptance(self.cfg, self.lat, self.fl, self.d, a, y, v, self.in_target, k,
                            xk[ego], wander[ego])  # fmt: skip


def _draw_attempt(cfg: SimConfig, index: int, attempt: int) -> _Attempt:
    """Every draw of one attempt: the manoeuvre, the fleet, the lanes' speeds, the start, the
    driver and the noise of every step."""
    reg = REGIMES[cfg.regime]
    # the manoeuvre depends on (seed, index) alone, so rejected attempts cannot skew the mix
    kind, lane_a, lane_b = _choose_kind(cfg, np.random.default_rng([cfg.seed, index]), reg.n_lanes)
    rng = np.random.default_rng([cfg.seed, index, attempt, 1])
    steps = int(round(cfg.sim_seconds / DT)) + 1
    direction = {"left": -1, "right": 1, "keep": 0}[kind]
    lanes = [ln for ln in (lane_a - 1, lane_a, lane_a + 1) if 1 <= ln <= reg.n_lanes]
    v_a = rng.uniform(*reg.lane_speed)
    lane_v = {
        lane_a - 1: max(1.5, v_a + rng.normal(*reg.left_gain)),
        lane_a: v_a,
        lane_a + 1: max(1.5, v_a + rng.normal(*reg.right_gain)),
    }
    fl = _draw_fleet(cfg, rng, lane_a, lanes, lane_v)
    prof = _lane_profiles(rng, reg, lanes, lane_v, steps)
    prof_arr = np.stack([prof.get(ln, np.zeros(steps)) for ln in range(reg.n_lanes + 2)])
    y, v = _initial_state(rng, fl, prof, lanes, lane_a, lane_v, v_a)
    n = len(fl.lane0)
    lat = _Lateral(cfg, rng, direction)
    lat.vary_pace(cfg, np.random.default_rng([cfg.seed, index, attempt, 2]), steps)
    lat.vary_finish(cfg, np.random.default_rng([cfg.seed, index, attempt, 3]))
    lat.vary_settle(cfg, np.random.default_rng([cfg.seed, index, attempt, 4]))
    if kind != "keep":
        lat.vary_abandon(cfg, np.random.default_rng([cfg.seed, index, attempt, 5]))
    d = _draw_driver(cfg, rng, lat, v_a)
    xi_e = rng.normal(size=(steps, n)) * 0.15 * np.sqrt(2 * DT / 1.0)
    w_e = rng.normal(size=(steps, n)) * np.sqrt(2 * DT / 1.5)
    target_centre = (
        (lane_b - 0.5) * LANE_WIDTH + direction * cfg.final_offset_mean + lat.final_offset
    )
    return _Attempt(
        cfg, index, attempt, kind, lane_a, lane_b, reg.n_lanes, fl, prof_arr, lat, d, xi_e, w_e,
        y, v, centre=(fl.lane0 - 0.5) * LANE_WIDTH, marking=min(lane_a, lane_b) * LANE_WIDTH,
        target_centre=target_centre, in_target=fl.lane0 == lane_b,
        xs=np.zeros((steps, n)), ys=np.zeros((steps, n)), vs=np.zeros((steps, n)),
        acc=np.zeros((steps, n)), end=steps,
    )  # fmt: skip


def _world_of(at: _Attempt) -> World | None:
    """The finished attempt as a :class:`World`, ``None`` where its manoeuvre did not fit."""
    cfg, d, lat, fl, end = at.cfg, at.d, at.lat, at.fl, at.end
    before, after = int(round(cfg.before_s / DT)), int(round(cfg.after_s / DT))
    crossed = at.known
    if at.rejected or crossed is None or crossed - before < 0 or crossed + after >= at.steps:
        return None
    return World(
        y=at.ys[:end].copy(),  # copies: the steps after the window are not kept alive
        v=at.vs[:end].copy(),
        a=at.acc[:end].copy(),
        x=at.xs[:end].copy(),
        length=fl.length,
        width=fl.width,
        kind=at.kind,
        lane_a=at.lane_a,
        lane_b=at.lane_b,
        n_lanes=at.n_lanes,
        ego=fl.ego,
        crossing_step=crossed,
        start_step=d.started,
        duration=lat.total(d.duration),
        info={
            "style": d.style,
            "has_front": bool(fl.n_ahead),
            "has_following": bool(fl.n_behind),
            "truck_ego": bool(fl.truck[fl.ego]),
            "intention_s": d.t_int,
            "aborted_attempt": bool(lat.abort),
            "two_phase": bool(lat.two_phase and at.kind != "keep"),
            "abandoned": bool(lat.abandon),
            "settle_m": lat.settle if at.kind != "keep" else 0.0,  # the correction after crossing
        },
    )


def _accelerate(a, y, v, xi, xi_e_k):
    """The step's noisy accelerations (clipped, never reversing), and the next y and v."""
    xi += -xi * DT / 1.0 + xi_e_k
    a = np.minimum(np.maximum(a + xi, -6.0), 3.0)
    a = np.where(v + a * DT < 0, -v / DT, a)
    return a, y + v * DT + 0.5 * a * DT**2, np.maximum(0.0, v + a * DT)


def simulate_world(
    cfg: SimConfig, index: int, attempt: int = 0, window_only: bool = False
) -> World | None:
    """Simulate scenario ``index`` alone (the reference of :func:`simulate_worlds`' batches);
    ``None`` when the manoeuvre did not fit in the window.

    ``window_only`` stops at the end of the -before..+after window, once its place is known
    (the scenario's tracks need nothing later; every draw is made up front, so what is
    simulated is the same either way). An attempt whose crossing can no longer fit is given up
    as soon as that is certain. Each step: lateral motion, crossing, longitudinal motion."""
    at = _draw_attempt(cfg, index, attempt)
    fl, y, v = at.fl, at.y, at.v
    xi, wander, wander_v, lane_now = at.xi, at.wander, at.wander_v, at.lane_now
    after = int(round(cfg.after_s / DT))
    for k in range(at.steps):
        if at.stops_before(k, window_only, after):
            break
        # --- lateral positions: every driver weaves in its lane, the ego moves
        wander_v += -wander_v * DT / 1.5 + fl.weave * at.w_e[k]
        wander += wander_v * DT - wander * DT / 4.0
        xk = at.centre + wander
        at.ego_step(k, xk, wander, lane_now)
        at.xs[k] = xk
        # --- longitudinal accelerations, the ego's gap acceptance
        a = _lane_accelerations(lane_now, fl, y, v, at.prof_arr, k)
        at.decide(k, a, y, v, xk, wander)
        at.ys[k], at.vs[k] = y, v
        at.acc[k], y, v = _accelerate(a, y, v, xi, at.xi_e[k])
    return _world_of(at)


def _padded(rows: np.ndarray, length: int) -> np.ndarray:
    """``rows`` [r, n] with zero rows after them to ``length``."""
    return np.concatenate([rows, np.zeros((length - len(rows), rows.shape[1]))])


class _Batch:
    """Attempts advanced together, each world at its own step (it joined at the step its
    attempt had reached): their vehicles' arrays concatenated world after world, each world's
    gap acceptance decided with the others' (:class:`_Drivers`), the ego's lateral move on each
    world's slice. Built from the attempts' states; :meth:`run` writes the states and the
    records back."""

    def __init__(self, ats: list[_Attempt]):
        self.ats = ats
        sizes = [len(at.fl.lane0) for at in ats]
        self.off = np.concatenate([[0], np.cumsum(sizes)])  # world w: off[w]:off[w + 1]
        cat = np.concatenate
        self.fl = _IdmParams(*(cat([getattr(at.fl, f) for at in ats]) for f in _IdmParams._fields))
        for f in ("y", "v", "xi", "wander", "wander_v", "lane_now", "centre"):
            setattr(self, f, cat([getattr(at, f) for at in ats]))
        self.k0 = np.array([at.k for at in ats])  # [W] each world's step at batch step 0
        self.kv0 = np.repeat(self.k0, sizes)  # [N] its vehicles'
        self.length = ats[0].steps - int(self.k0.min())  # batch steps to the last world's end
        rows = ats[0].prof_arr.shape[0]  # lanes + 2, one regime per batch
        self.base = np.repeat(np.arange(len(ats)) * rows, sizes)  # [N] world's first key
        self.prof = cat([at.prof_arr for at in ats])  # [worlds * rows, steps]
        # [batch steps, N]: world w's step k0[w] + i at row i
        self.w_e = cat([_padded(at.w_e[at.k :], self.length) for at in ats], axis=1)
        self.xi_e = cat([_padded(at.xi_e[at.k :], self.length) for at in ats], axis=1)
        self.rec = {f: np.empty(self.w_e.shape) for f in ("xs", "ys", "vs", "acc")}
        self.wid = np.repeat(np.arange(len(ats)), sizes)  # [N] each vehicle's world
        self.drivers = _Drivers(ats, self.off)
        self.ego = self.drivers.ego  # [W]
        self.in_target = cat([at.in_target for at in ats])  # [N]
        self._sorted = self._sorted_key = self._sorted_lanes = None  # the last step's lanes

    def _lanes(self, key, y) -> _Lanes:
        """The :class:`_Lanes` of ``np.lexsort((-y, key))``: last step's where its order still
        holds (no lane change, each lane's y strictly decreasing along it, so the sort is
        unique), else sorted anew."""
        o = self._sorted
        if o is not None and np.array_equal(key, self._sorted_key):
            ko, yo = key[o], y[o]
            if not np.any((ko[1:] == ko[:-1]) & (yo[1:] >= yo[:-1])):
                return self._sorted_lanes
        self._sorted, self._sorted_key = np.lexsort((-y, key)), key
        self._sorted_lanes = _lanes(key, self.fl, self._sorted)
        return self._sorted_lanes

    def _target_gaps(self, dec, y, v) -> tuple:
        """:func:`_gaps_to_ego` of the worlds ``dec`` [D], all at once: the ego's nearest
        leader (the least y above its own, the first vehicle of a tie) and follower (the
        greatest y below) in its target lane, and the follower's leader there (the ego's
        leader: no vehicle of that lane lies between the two, unless one is level with the
        ego), as (leader, gap, dv, follower, gap, follower's leader) [D] each."""
        W = len(self.ats)
        on = np.zeros(W, bool)
        on[dec] = True
        wid, ego = self.wid, self.ego
        ye = y[ego][wid]  # [N] the ego's y in each vehicle's world
        tgt = on[wid] & self.in_target
        out = {}
        for name, mask, sign in (("lead", tgt & (y > ye), 1.0), ("foll", tgt & (y < ye), -1.0)):
            pos = np.flatnonzero(mask)
            order = np.lexsort((pos, sign * y[pos], wid[pos]))  # per world: nearest first
            pos, w = pos[order], wid[pos[order]]
            first = np.concatenate(([True], w[1:] != w[:-1]))[: len(w)]
            j = np.full(W, -1)
            j[w[first]] = pos[first]
            out[name] = j
        length = self.fl.length
        e, j, f = ego[dec], out["lead"][dec], out["foll"][dec]
        has_j, has_f = j >= 0, f >= 0  # (index -1 below reads a vehicle that is masked out)
        jf = np.where(has_f, j, -1)
        for d in np.flatnonzero(has_f & np.isin(dec, wid[tgt & (y == ye)])).tolist():
            m = np.flatnonzero(tgt & (wid == dec[d]) & (y > y[f[d]]))  # one level with the ego
            jf[d] = m[np.argmin(y[m])]
        return (j, np.where(has_j, y[j] - length[j] - y[e], np.inf),
                np.where(has_j, v[e] - v[j], 0.0),
                f, np.where(has_f, y[e] - length[e] - y[f], np.inf), jf)  # fmt: skip

    def run(self, window_only: bool, after: int, stop_after: int) -> None:
        """Steps every world from its own until ``stop_after`` of the attempts have stopped
        (or every one)."""
        ats, off, fl, drivers = self.ats, self.off, self.fl, self.drivers
        sl = [slice(off[w], off[w + 1]) for w in range(len(ats))]
        y, v, xi, wander, wander_v = self.y, self.v, self.xi, self.wander, self.wander_v
        lane_now, rec, k0, steps = self.lane_now, self.rec, self.k0, ats[0].steps
        done = np.array([at.done for at in ats])
        stopped = int(done.sum())
        # each world's stop is checked from the step it can come (moved by a crossing, at the
        # last step at the latest), and its ego moved from the step its motion can differ from
        # its weaving
        check = np.array([min(at.stops_from(window_only, after), steps) for at in ats])
        acts = np.array([at.acts_from for at in ats])
        i = 0
        for i in range(self.length + 1):
            k = k0 + i  # [W] each world's step
            for w in np.flatnonzero(~done & (check <= k)).tolist():
                at = ats[w]
                if k[w] == steps:  # ran to the last step
                    at.done = True
                else:
                    at.stops_before(int(k[w]), window_only, after)
                done[w] = at.done
                stopped += at.done
            if stopped >= stop_after or done.all():
                break
            # --- lateral positions: every driver weaves in its lane, the egos move
            wander_v += -wander_v * DT / 1.5 + fl.weave * self.w_e[i]
            wander += wander_v * DT - wander * DT / 4.0
            xk = self.centre + wander
            for w in np.flatnonzero(~done & (k >= acts)).tolist():
                at = ats[w]
                if at.ego_step(int(k[w]), xk[sl[w]], wander[sl[w]], lane_now[sl[w]]):
                    check[w] = min(at.stops_from(window_only, after), steps)
                    drivers.crossed[w] = k[w]
            rec["xs"][i] = xk
            # --- longitudinal accelerations, the egos' gap acceptance (the steps of worlds
            # that are done held at the last: their vehicles are not read)
            key = self.base + lane_now
            kv = np.minimum(self.kv0 + i, steps - 1)
            a = _lane_accelerations(key, fl, y, v, self.prof, kv, lanes=self._lanes(key, y))
            dec = np.flatnonzero(~done & drivers.deciding(k))
            if len(dec):
                gaps = self._target_gaps(dec, y, v)
                drivers.decide(dec, k[dec], a, y, v, xk, wander, gaps, fl)
            rec["ys"][i], rec["vs"][i] = y, v
            rec["acc"][i], y, v = _accelerate(a, y, v, xi, self.xi_e[i])
        self.y, self.v = y, v
        self._write_back(i, sl)

    def _write_back(self, i: int, sl: list) -> None:
        """The records of batch steps 0..``i`` into each attempt, and the state of those still
        running."""
        for w, at in enumerate(self.ats):
            k0 = int(self.k0[w])
            upto = min(k0 + i, at.end)
            for f, r in self.rec.items():
                getattr(at, f)[k0:upto] = r[: upto - k0, sl[w]]
            if not at.done:
                at.k = k0 + i
                for f in ("y", "v", "xi", "wander", "wander_v", "lane_now"):
                    setattr(at, f, getattr(self, f)[sl[w]].copy())


class _IdmParams(NamedTuple):
    """The per-vehicle parameters of the batched step, concatenated over worlds."""

    v0: np.ndarray
    T: np.ndarray
    s0: np.ndarray
    amax: np.ndarray
    bcomf: np.ndarray
    length: np.ndarray
    weave: np.ndarray


def _add_noise(x, rng, sd):
    """AR(1)-correlated tracking noise along time (axis 0)."""
    e = np.zeros_like(x)
    rho = 0.8
    w = rng.normal(size=x.shape) * sd * np.sqrt(1 - rho**2)
    e[0] = rng.normal(size=x.shape[1:]) * sd
    for k in range(1, len(x)):
        e[k] = rho * e[k - 1] + w[k]
    return x + e


def world_states(world: World, cfg: SimConfig, index: int) -> dict[str, np.ndarray]:
    """x, y, vx, vy, ax, ay of every vehicle [steps, n] (noise added when configured).

    Rates are backward differences: nothing at a frame depends on a later frame.
    """
    x, y = world.x, world.y
    vx = causal_diff(x)
    ax = causal_diff(vx)
    vy, ay = world.v, world.a
    if cfg.noise:
        rng = np.random.default_rng([cfg.seed, index, 10_000])
        x = _add_noise(x, rng, cfg.noise_x_sd)
        y = _add_noise(y, rng, cfg.noise_y_sd)
        vx, vy = causal_diff(x), causal_diff(y)
        ax, ay = causal_diff(vx), causal_diff(vy)
    return {"x": x, "y": y, "vx": vx, "vy": vy, "ax": ax, "ay": ay}


def _track_columns(world: World, cfg: SimConfig, index: int, sid: str) -> dict:
    """The columns (schema version 2) of one world's -before..+after window, as arrays."""
    st = world_states(world, cfg, index)
    steps, n = world.x.shape
    before = int(round(cfg.before_s / DT))
    after = int(round(cfg.after_s / DT))
    k = np.arange(world.crossing_step - before, world.crossing_step + after + 1)
    lanes = (np.floor(st["x"][k] / LANE_WIDTH) + 1).astype(np.int64)
    lanes[:, world.ego] = world.lane_ids()[k, world.ego]  # the crossing from the true position
    K = len(k)
    d = {
        "scenario_id": np.full(K * n, sid, dtype=object),
        "agent_id": np.repeat(np.arange(n), K),
        "is_ego": np.repeat(np.arange(n) == world.ego, K),
        "frame": np.tile(k, n).astype(np.int64),
        "t": np.tile(np.round((k - world.crossing_step) * DT, 6), n),
    }
    for c in ("x", "y", "vx", "vy", "ax", "ay"):
        d[c] = st[c][k].T.ravel()
    d["length"] = np.repeat(world.length, K)
    d["width"] = np.repeat(world.width, K)
    d["lane_id"] = lanes.T.ravel()
    return d


def world_tracks(world: World, cfg: SimConfig, index: int, sid: str) -> pd.DataFrame:
    """The tracks (schema version 2) of one world's -before..+after window."""
    return pd.DataFrame(_track_columns(world, cfg, index, sid))


def simulate_worlds(
    cfg: SimConfig,
    progress: bool = False,
    window_only: bool = False,
    batch: int = 256,
    indices: range | None = None,
) -> tuple[list[tuple[str, World]], int]:
    """Simulated worlds (every vehicle; the whole simulation, or up to the end of the scenario's
    window with ``window_only``) with their scenario ids, and the count of rejected attempts;
    of the scenarios ``indices`` (default: all ``cfg.n_scenarios``).

    ``batch`` attempts run side by side (:class:`_Batch`), each world at its own step: whenever
    a quarter of them have stopped (their window complete, or rejected), the arrays are built
    anew with other attempts in their places: a rejected attempt's next one, queued after the
    scenarios not yet begun; once none is waiting, the next attempts of scenarios still
    running, ahead of need (:class:`_Attempts`), so that the last rejections do not run
    alone. Scenario ``i`` is what :func:`simulate_world` gives for ``(cfg, i)`` at its first
    accepted attempt, whatever the batch size; the rejected attempts counted are those before
    it."""
    from tqdm.auto import tqdm

    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    indices = range(cfg.n_scenarios) if indices is None else indices
    after = int(round(cfg.after_s / DT))
    book = _Attempts(cfg, indices)
    running: list[_Attempt] = []
    with tqdm(total=len(indices), disable=not progress, desc="simulating", unit="scen") as bar:
        while True:
            running += book.draw(batch, running)
            if not running:
                break
            _Batch(running).run(window_only, after, stop_after=max(1, len(running) // 4))
            for at in running:
                if at.done:
                    bar.update(book.ended(at))
            running = [at for at in running if not at.done and at.index not in book.worlds]
    worlds = book.worlds
    return [(f"sim-{cfg.regime}-s{cfg.seed}-{i:05d}", worlds[i]) for i in indices], book.rejected


class _Attempts:
    """Which attempts of which scenarios to simulate, and their outcomes: a scenario's world is
    its first accepted attempt's, once every attempt before it is known rejected."""

    MAX = 50  # attempts a scenario may take
    # attempts ahead of need fill the arrays only where fewer than an eighth of them are
    # running (the last scenarios; earlier, they would crowd out the attempts that are
    # needed), two of a scenario at most. Measured on 200 scenarios: 1-3 ahead below 1/8-1/4
    # within this machine's noise of each other, ahead from the start slower, four ahead
    # from the start much slower (docs/performance.md)
    AHEAD = 2
    FILL_BELOW = 1 / 8

    def __init__(self, cfg: SimConfig, indices):
        self.cfg = cfg
        self.next = {i: 0 for i in indices}  # the next attempt of each scenario to draw
        self.due = deque(indices)  # scenarios whose next attempt is needed
        self.outcomes: dict[int, dict] = {i: {} for i in indices}  # attempt: world or None
        self.worlds: dict[int, World] = {}
        self.rejected = 0

    def draw(self, batch: int, running: list) -> list[_Attempt]:
        """Attempts to join the ``running`` ones, up to ``batch`` in all: those needed first,
        then, where few are running, the next ones of those scenarios (the fewest in the
        arrays first)."""
        out, room = [], batch - len(running)
        while room > len(out) and self.due:
            out.append(self._draw(self.due.popleft()))
        if room > len(out) and len(running) + len(out) < self.FILL_BELOW * batch:
            ahead = {}
            for at in running + out:
                ahead[at.index] = ahead.get(at.index, 0) + 1
            for i in sorted(ahead, key=lambda i: (ahead[i], i)):
                while (room > len(out) and ahead[i] < self.AHEAD and i not in self.worlds
                       and self.next[i] < self.MAX):  # fmt: skip
                    out.append(self._draw(i))
                    ahead[i] += 1
        return out

    def _draw(self, i: int) -> _Attempt:
        self.next[i] += 1
        return _draw_attempt(self.cfg, i, self.next[i] - 1)

    def ended(self, at: _Attempt) -> int:
        """Record a stopped attempt (its :class:`World`, or ``None`` where it was rejected); 1
        where its scenario is decided now, else 0."""
        i = at.index
        if i in self.worlds:
            return 0  # an attempt ahead of need, after the accepted one: no World is built
        outcome = self.outcomes[i]
        outcome[at.attempt] = _world_of(at)
        first = 0
        while first in outcome and outcome[first] is None:
            first += 1
        if first in outcome:  # accepted, and every attempt before it rejected
            self.worlds[i], self.rejected = outcome[first], self.rejected + first
            del self.outcomes[i]
            return 1
        if first >= self.MAX:
            raise RuntimeError(
                f"scenario {i}: no manoeuvre in {self.MAX} attempts (regime {self.cfg.regime})"
            )
        if first == self.next[i]:  # every attempt drawn was rejected: the next is needed
            self.due.append(i)
        return 0


def _scenario_row(sid: str, w: World, cfg: SimConfig) -> dict:
    """The scenarios-table row of one world."""
    return scenario_row(
        sid,
        w.kind,
        "simulator",
        REGIMES[cfg.regime].site,
        origin_lane=w.lane_a,
        target_lane=w.lane_b,
        lane_x0=0.0,
        lane_width=LANE_WIDTH,
        n_lanes=w.n_lanes,
        lc_duration_s=w.duration if w.kind != "keep" else np.nan,
        reaction=w.info["style"],
        maneuver_start_t=(
            (w.start_step - w.crossing_step) * DT if w.start_step is not None else np.nan
        ),
        intention_t=w.info["intention_s"] - w.crossing_step * DT,
        aborted_attempt=w.info["aborted_attempt"],
        two_phase=w.info["two_phase"],
        abandoned=w.info["abandoned"],
    )


def _simulate_part(cfg: SimConfig, indices: range, progress: bool = False, chunk: int = 256):
    """The scenarios ``indices``: their tracks' columns (a list of arrays each, one array a
    chunk, in scenario order), their scenario rows and the rejected attempts. A worker's share
    of :func:`simulate`.

    Simulated ``chunk`` scenarios at a time, each chunk's worlds and per-world columns dropped
    once its rows are joined: the memory is about that of the rows."""
    from tqdm.auto import tqdm

    cols: dict[str, list] = {}
    rows, rejected = [], 0
    with tqdm(total=len(indices), disable=not progress, desc="simulating", unit="scen") as bar:
        for lo in range(0, len(indices), chunk):
            part = indices[lo : lo + chunk]
            worlds, r = simulate_worlds(cfg, window_only=True, indices=part)
            rejected += r
            per = [_track_columns(w, cfg, i, sid)
                   for i, (sid, w) in zip(part, worlds, strict=True)]  # fmt: skip
            rows += [_scenario_row(sid, w, cfg) for sid, w in worlds]
            del worlds
            for c in per[0]:
                cols.setdefault(c, []).append(np.concatenate([d[c] for d in per]))
            bar.update(len(part))
    return cols, rows, rejected


def simulate(
    cfg: SimConfig | None = None, progress: bool = False, workers: int = 1, **kwargs
) -> ScenarioSet:
    """Simulate ``cfg.n_scenarios`` scenarios; keywords override fields of ``cfg``.

    ``workers`` processes simulate contiguous shares of the scenarios; scenario ``i`` depends
    on ``(seed, i)`` alone, so the set is the same whatever the count."""
    cfg = SimConfig(**{**(asdict(cfg) if cfg else {}), **kwargs})
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    n = cfg.n_scenarios
    if workers == 1 or n < 2:
        parts = [_simulate_part(cfg, range(n), progress)]
    else:
        parts = _simulate_parallel(cfg, workers, progress)
    return _as_set(parts, cfg)


def _as_set(parts: list, cfg: SimConfig, split: str = "") -> ScenarioSet:
    """The scenario set of :func:`_simulate_part`'s results (in scenario order)."""
    meta = {
        "generator": "arnp_pyro.data.simulator",
        "config": asdict(cfg),
        "rejected_attempts": sum(p[2] for p in parts),
    }
    tracks = pd.DataFrame({c: _joined([a for p in parts for a in p[0].pop(c)])
                           for c in list(parts[0][0])})  # fmt: skip
    rows = pd.DataFrame([r for p in parts for r in p[1]])
    if split:
        rows["split"] = split
    return ScenarioSet(tracks, rows, meta)  # the table built once for all worlds


def simulate_to(
    path,
    cfg: SimConfig | None = None,
    progress: bool = False,
    workers: int = 1,
    part: int = 512,
    split: str = "",
    **kwargs,
) -> ScenarioFolder:
    """Simulate into the scenario-set folder ``path``, ``part`` scenarios at a time, each part's
    tracks appended to the file as they are made: about one part's memory per process, whatever
    ``n_scenarios``. The same set as ``simulate(...)`` saved (every scenario named ``split``
    where given); written under a temporary name and renamed into place when whole."""
    cfg = SimConfig(**{**(asdict(cfg) if cfg else {}), **kwargs})
    if workers < 1 or part < 1:
        raise ValueError(f"workers and part must be >= 1, got {workers}, {part}")
    from tqdm.auto import tqdm

    n = cfg.n_scenarios
    shares = [range(lo, min(lo + part, n)) for lo in range(0, n, part)]
    rejected = 0
    bar = tqdm(total=n, disable=not progress, desc="simulating", unit="scen")
    with ScenarioWriter(path) as w:
        for r, res in zip(shares, _parts_in_order(cfg, shares, workers), strict=True):
            rejected += res[2]
            one = _as_set([res], cfg, split)
            w.write(one)
            bar.update(len(r))
        w.meta = {**one.meta, "rejected_attempts": rejected}
    bar.close()
    return ScenarioFolder(path)


def _parts_in_order(cfg: SimConfig, shares: list, workers: int):
    """:func:`_simulate_part` of each share, in order: here, or in ``workers`` spawned
    processes (at most two shares a worker waiting to be written)."""
    if workers == 1:
        for r in shares:
            yield _simulate_part(cfg, r)
        return
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as ex:
        futs = deque()
        for r in shares:
            futs.append(ex.submit(_simulate_part, cfg, r))
            if len(futs) >= 2 * workers:
                yield futs.popleft().result()
        while futs:
            yield futs.popleft().result()


def _joined(arrays: list) -> np.ndarray:
    """The arrays end to end (the one array itself, without a copy)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def _simulate_parallel(cfg: SimConfig, workers: int, progress: bool) -> list:
    """:func:`_simulate_part` of about four contiguous shares a worker, in ``workers`` spawned
    processes (:func:`_parts_in_order`), in scenario order."""
    from tqdm.auto import tqdm

    n = cfg.n_scenarios
    edges = np.linspace(0, n, min(n, 4 * workers) + 1).round().astype(int)
    shares = [range(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    parts = []
    with tqdm(total=n, disable=not progress, desc=f"simulating ({workers} workers)",
              unit="scen") as bar:  # fmt: skip
        for r, part in zip(shares, _parts_in_order(cfg, shares, workers), strict=True):
            parts.append(part)
            bar.update(len(r))
    return parts
