"""Many worlds stepped together, each at its own step (:class:`Batch`), and the attempts that
feed it (:class:`Attempts`): the fast path of :func:`simulate_worlds`.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np

from ..schema import (
    DT,
)
from .config import SimConfig, World
from .decisions import Drivers, Lanes, lane_accelerations, lane_structure
from .world import Attempt, accelerate, draw_attempt, world_of


def _padded(rows: np.ndarray, length: int) -> np.ndarray:
    """``rows`` [r, n] with zero rows after them to ``length``."""
    return np.concatenate([rows, np.zeros((length - len(rows), rows.shape[1]))])


class _Batch:
    """Attempts advanced together, each world at its own step (it joined at the step its
    attempt had reached): their vehicles' arrays concatenated world after world, each world's
    gap acceptance decided with the others' (:class:`Drivers`), the ego's lateral move on each
    world's slice. Built from the attempts' states; :meth:`run` writes the states and the
    records back."""

    def __init__(self, ats: list[Attempt]):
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
        self.drivers = Drivers(ats, self.off)
        self.ego = self.drivers.ego  # [W]
        self.in_target = cat([at.in_target for at in ats])  # [N]
        self._sorted = self._sorted_key = self._sorted_lanes = None  # the last step's lanes

    def _lanes(self, key, y) -> Lanes:
        """The :class:`Lanes` of ``np.lexsort((-y, key))``: last step's where its order still
        holds (no lane change, each lane's y strictly decreasing along it, so the sort is
        unique), else sorted anew."""
        o = self._sorted
        if o is not None and np.array_equal(key, self._sorted_key):
            ko, yo = key[o], y[o]
            if not np.any((ko[1:] == ko[:-1]) & (yo[1:] >= yo[:-1])):
                return self._sorted_lanes
        self._sorted, self._sorted_key = np.lexsort((-y, key)), key
        self._sorted_lanes = lane_structure(key, self.fl, self._sorted)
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
            a = lane_accelerations(key, fl, y, v, self.prof, kv, lanes=self._lanes(key, y))
            dec = np.flatnonzero(~done & drivers.deciding(k))
            if len(dec):
                gaps = self._target_gaps(dec, y, v)
                drivers.decide(dec, k[dec], a, y, v, xk, wander, gaps, fl)
            rec["ys"][i], rec["vs"][i] = y, v
            rec["acc"][i], y, v = accelerate(a, y, v, xi, self.xi_e[i])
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
    running: list[Attempt] = []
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
    # from the start much slower (docs/log/performance.md)
    AHEAD = 2
    FILL_BELOW = 1 / 8

    def __init__(self, cfg: SimConfig, indices):
        self.cfg = cfg
        self.next = {i: 0 for i in indices}  # the next attempt of each scenario to draw
        self.due = deque(indices)  # scenarios whose next attempt is needed
        self.outcomes: dict[int, dict] = {i: {} for i in indices}  # attempt: world or None
        self.worlds: dict[int, World] = {}
        self.rejected = 0

    def draw(self, batch: int, running: list) -> list[Attempt]:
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

    def _draw(self, i: int) -> Attempt:
        self.next[i] += 1
        return draw_attempt(self.cfg, i, self.next[i] - 1)

    def ended(self, at: Attempt) -> int:
        """Record a stopped attempt (its :class:`World`, or ``None`` where it was rejected); 1
        where its scenario is decided now, else 0."""
        i = at.index
        if i in self.worlds:
            return 0  # an attempt ahead of need, after the accepted one: no World is built
        outcome = self.outcomes[i]
        outcome[at.attempt] = world_of(at)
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
