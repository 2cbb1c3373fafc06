"""One world simulated step by step: an attempt drawn for a scenario, its steps, and the
:class:`World` it makes when accepted (:func:`simulate_world`, the one-world reference).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schema import (
    DT,
)
from .config import SimConfig, World
from .decisions import crossed_now, gap_acceptance, lane_accelerations
from .fleet import Driver, Fleet, draw_driver, draw_fleet, ego_lateral, initial_state, lane_profiles
from .motion import Lateral, choose_kind


@dataclass
class Attempt:
    """One attempt at a scenario, every draw made up front, and its state while it runs
    (mutated step by step: by :func:`simulate_world`, or by a :class:`_Batch` beside others)."""

    cfg: SimConfig
    index: int
    attempt: int
    kind: str
    lane_a: int
    lane_b: int
    n_lanes: int
    fl: Fleet
    prof_arr: np.ndarray  # [n_lanes + 2, steps] each lane's head speed (row 0 and unused: 0)
    lat: Lateral
    d: Driver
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
        xk[ego] = ego_lateral(self.cfg, self.lat, d, self.kind, k, xk[ego], wander[ego],
                               self.target_centre)  # fmt: skip
        if d.crossed is None and d.started is not None:
            if crossed_now(self.lat, d, xk[ego], self.lane_a, self.lane_b, self.marking):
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
        by the reference's rule (:func:`gap_acceptance`)."""
        if self.deciding(k):
            ego = self.fl.ego
            gap_acceptance(self.cfg, self.lat, self.fl, self.d, a, y, v, self.in_target, k,
                            xk[ego], wander[ego])  # fmt: skip


def draw_attempt(cfg: SimConfig, index: int, attempt: int) -> Attempt:
    """Every draw of one attempt: the manoeuvre, the fleet, the lanes' speeds, the start, the
    driver and the noise of every step."""
    reg = cfg.road()
    w = cfg.lane_width
    # the manoeuvre depends on (seed, index) alone, so rejected attempts cannot skew the mix
    kind, lane_a, lane_b = choose_kind(cfg, np.random.default_rng([cfg.seed, index]), reg.n_lanes)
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
    fl = draw_fleet(cfg, rng, lane_a, lanes, lane_v)
    prof = lane_profiles(rng, reg, lanes, lane_v, steps)
    prof_arr = np.stack([prof.get(ln, np.zeros(steps)) for ln in range(reg.n_lanes + 2)])
    y, v = initial_state(rng, fl, prof, lanes, lane_a, lane_v, v_a)
    n = len(fl.lane0)
    lat = Lateral(cfg, rng, direction)
    lat.vary_pace(cfg, np.random.default_rng([cfg.seed, index, attempt, 2]), steps)
    lat.vary_finish(cfg, np.random.default_rng([cfg.seed, index, attempt, 3]))
    lat.vary_settle(cfg, np.random.default_rng([cfg.seed, index, attempt, 4]))
    if kind != "keep":
        lat.vary_abandon(cfg, np.random.default_rng([cfg.seed, index, attempt, 5]))
    d = draw_driver(cfg, rng, lat, v_a)
    xi_e = rng.normal(size=(steps, n)) * 0.15 * np.sqrt(2 * DT / 1.0)
    w_e = rng.normal(size=(steps, n)) * np.sqrt(2 * DT / 1.5)
    target_centre = (lane_b - 0.5) * w + direction * cfg.final_offset_mean + lat.final_offset
    return Attempt(
        cfg, index, attempt, kind, lane_a, lane_b, reg.n_lanes, fl, prof_arr, lat, d, xi_e, w_e,
        y, v, centre=(fl.lane0 - 0.5) * w, marking=min(lane_a, lane_b) * w,
        target_centre=target_centre, in_target=fl.lane0 == lane_b,
        xs=np.zeros((steps, n)), ys=np.zeros((steps, n)), vs=np.zeros((steps, n)),
        acc=np.zeros((steps, n)), end=steps,
    )  # fmt: skip


def world_of(at: Attempt) -> World | None:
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
        lane_width=cfg.lane_width,
    )


def accelerate(a, y, v, xi, xi_e_k):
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
    at = draw_attempt(cfg, index, attempt)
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
        a = lane_accelerations(lane_now, fl, y, v, at.prof_arr, k)
        at.decide(k, a, y, v, xk, wander)
        at.ys[k], at.vs[k] = y, v
        at.acc[k], y, v = accelerate(a, y, v, xi, at.xi_e[k])
    return world_of(at)
