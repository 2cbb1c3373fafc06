"""The ego's decision and the reactions around it: lanes' follower structure, the MOBIL-style
gap acceptance (scalar and over many worlds at once, :class:`Drivers`), the crossing test.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..schema import (
    DT,
)
from .fleet import Driver, Fleet
from .motion import idm_acc


class Lanes(NamedTuple):
    """Who follows whom in the lanes (one ``np.lexsort((-y, key))`` order), with the IDM
    parameters gathered for it: what a step of :func:`lane_accelerations` needs besides the
    positions and speeds (the same while no vehicle overtakes or changes lane)."""

    fo: np.ndarray  # [F] the vehicles behind a leader
    ld: np.ndarray  # [F] their leaders
    idm: tuple  # v0, T, s0, amax, bcomf of fo
    lead_length: np.ndarray  # [F]
    heads: np.ndarray  # [H] each lane's first vehicle
    head_key: np.ndarray  # [H] its lane
    head_amax: np.ndarray  # [H]


def lane_structure(key, fl, order) -> Lanes:
    """The :class:`Lanes` of ``order`` (``key`` [n] each vehicle's lane, ``fl`` the IDM
    parameters [n])."""
    lo = key[order]
    has_leader = np.concatenate(([False], lo[1:] == lo[:-1]))
    lead_of = np.concatenate((order[:1], order[:-1]))
    fo, ld, heads = order[has_leader], lead_of[has_leader], order[~has_leader]
    idm = (fl.v0[fo], fl.T[fo], fl.s0[fo], fl.amax[fo], fl.bcomf[fo])
    return Lanes(fo, ld, idm, fl.length[ld], heads, key[heads], fl.amax[heads])


def lane_accelerations(key, fl, y, v, prof, k, lanes=None) -> np.ndarray:
    """IDM for every vehicle behind its lane's leader; a lane's head tracks the lane's speed.

    ``key`` [n] is each vehicle's lane (in a batch of worlds one integer of world and lane),
    ``prof`` [keys, steps] the head speed of each at step ``k`` (an int, or [n]: each vehicle's
    world's step); ``fl`` holds the IDM parameters [n]; ``lanes`` is the :class:`Lanes` of
    ``np.lexsort((-y, key))``, where known."""
    if lanes is None:
        lanes = lane_structure(key, fl, np.lexsort((-y, key)))
    fo, ld, heads = lanes.fo, lanes.ld, lanes.heads
    a = np.empty(len(y))
    a[fo] = idm_acc(v[fo], *lanes.idm, y[ld] - lanes.lead_length - y[fo], v[fo] - v[ld])
    # np.minimum(np.maximum(.)) is np.clip without its per-call overhead (same values)
    kh = k if np.ndim(k) == 0 else k[heads]
    a[heads] = np.minimum(np.maximum((prof[lanes.head_key, kh] - v[heads]) / 1.5, -3.0),
                          lanes.head_amax)  # fmt: skip
    return a


def _gaps_to_ego(fl: Fleet, y, v, members):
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


def _target_lane_follower(fl: Fleet, d: Driver, a, y, v, in_target, f, gap_f, tk) -> None:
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


def gap_acceptance(
    cfg, lat, fl: Fleet, d: Driver, a, y, v, in_target, k, x_ego, wander_ego, gaps=None
):
    """MOBIL-style: the ego starts its move when the target gap is safe and the incentive beats
    a threshold that falls with the time since its intention; a first attempt may be given up.
    ``gaps``: :func:`_gaps_to_ego` of the target lane where it is known already.

    One world in Python scalars: the reference's rule (:func:`simulate_world`), written apart
    from the batch's :class:`Drivers` so that each checks the other."""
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


class Drivers:
    """The egos of several worlds deciding at once (MOBIL-style gap acceptance, and the target
    lane's follower reacting): their :class:`Driver` s' parameters and state in arrays over
    worlds [W], every change of state written back to the driver as it happens. The rule of
    :func:`gap_acceptance`, which the one-world reference keeps, so that a test of the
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
            return idm_acc(v[i], fl.v0[i], T, s0, fl.amax[i], fl.bcomf[i], gap, dv, pow_square=True)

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


def crossed_now(lat, d: Driver, x_ego: float, lane_a: int, lane_b: int, marking: float) -> bool:
    if lat.abandon:  # t = 0 half-way to where it stops; it keeps its lane
        return d.frac >= 0.5 * lat.abandon_frac
    return (lane_b < lane_a and x_ego < marking) or (lane_b > lane_a and x_ego >= marking)
