"""Motion rules of the simulator: the Intelligent Driver Model, the minimum-jerk lateral move
with its variability (:class:`Lateral`), and the manoeuvre drawn for a scenario.
"""

from __future__ import annotations

import math

import numpy as np

from ..schema import (
    DT,
)
from .config import SimConfig


def first_order_filter(a: float, e: np.ndarray) -> np.ndarray:
    """``u[0] = e[0]``, ``u[i] = a u[i - 1] + e[i]`` (``scipy.signal.lfilter``, imported when
    first used: ``scipy.signal`` takes 0.8 s to import, which every process that only reads a
    saved set would pay)."""
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -a], e)


def idm_acc(v, v0, T, s0, amax, b, gap, dv, pow_square: bool = False):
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


def idm1(v, v0, T, s0, amax, b, gap, dv) -> float:
    """:func:`idm_acc` of one vehicle in Python floats, without numpy's per-call cost on
    scalars (the reference's rule, :func:`gap_acceptance`), the same IEEE operations as
    ``idm_acc(..., pow_square=True)``: both powers by numpy's ``pow``, as the batch takes
    them."""
    v, v0, T, s0, amax, b, gap, dv = map(float, (v, v0, T, s0, amax, b, gap, dv))
    s_star = s0 + max(0.0, v * T + v * dv / (2.0 * math.sqrt(amax * b)))
    p4, p2 = np.power((v / max(v0, 0.1), s_star / max(gap, 0.1)), _POWERS).tolist()
    return amax * (1.0 - p4 - p2)


def _quintic(tau):
    tau = min(max(float(tau), 0.0), 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


class Lateral:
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
        u = first_order_filter(a, e)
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


def choose_kind(cfg: SimConfig, rng, n_lanes: int) -> tuple[str, int, int]:
    u = rng.random()
    if u < cfg.keep_fraction:
        lane_a = int(rng.integers(1, n_lanes + 1))
        return "keep", lane_a, lane_a
    if rng.random() < cfg.left_fraction:
        lane_a = int(rng.integers(2, n_lanes + 1))
        return "left", lane_a, lane_a - 1
    lane_a = int(rng.integers(1, n_lanes))
    return "right", lane_a, lane_a + 1
