"""The road of a CommonRoad scenario: lane numbers from the lanelet network, carriageways (one
per driving direction), and the curvilinear road frame (:class:`RoadFrame`) along a smoothed
reference line, in which tracks are read as lateral and longitudinal positions.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from arnp_pyro.data.schema import (
    SchemaError,
)

#: resampling step and smoothing scale of the reference line, m
_REF_STEP = 0.5


_REF_SMOOTH = 2.0


def lane_numbers(network, main_lanes=None) -> tuple[dict[int, int], dict[str, list[int]]]:
    """Lane number of every lanelet (1 = leftmost) and the lanes by kind.

    Returns ``(number_of, kinds)`` with ``kinds = {"main": [...], "auxiliary": [...],
    "ramp": [...]}``.
    """
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}
    if not lanelets:
        raise SchemaError("the lanelet network is empty (no <lanelet> element)")

    def same(ll, side):
        adj = getattr(ll, f"adj_{side}")
        return (
            adj is not None and bool(getattr(ll, f"adj_{side}_same_direction")) and adj in lanelets
        )

    number = {}
    for lid, ll in lanelets.items():
        n, cur, seen = 1, ll, {lid}
        while same(cur, "left"):
            cur = lanelets[cur.adj_left]
            if cur.lanelet_id in seen:
                raise SchemaError(f"lanelet id={lid}: its adjacentLeft links form a cycle")
            seen.add(cur.lanelet_id)
            n += 1
        number[lid] = n
    parallel = any(same(ll, "right") for ll in lanelets.values())
    isolated = [
        lid for lid, ll in lanelets.items() if not same(ll, "left") and not same(ll, "right")
    ]
    # a lanelet without neighbours between two pieces of one lane (MONA's maps have such
    # segments where the lane count changes) is a piece of that lane, not a ramp
    alone = set(isolated)

    def reach(lid, attr):
        cur, seen = lid, {lid}
        while True:
            nxt = [n for n in getattr(lanelets[cur], attr) if n in lanelets and n not in seen]
            if len(nxt) != 1:
                return None
            cur = nxt[0]
            if cur not in alone:
                return cur
            seen.add(cur)

    within = {}
    for lid in isolated:
        a, b = reach(lid, "predecessor"), reach(lid, "successor")
        if a is not None and b is not None and number[a] == number[b]:
            within[lid] = number[a]
    number.update(within)
    isolated = [lid for lid in isolated if lid not in within]
    n_lanes = max(number.values())
    ramp = n_lanes + 1
    if parallel:
        for lid in isolated:
            number[lid] = ramp
    lanes = sorted(set(v for k, v in number.items() if not (parallel and k in isolated)))
    main = [ln for ln in lanes if main_lanes is None or ln in main_lanes]
    kinds = {
        "main": main,
        "auxiliary": [ln for ln in lanes if ln not in main],
        "ramp": [ramp] if parallel and isolated else [],
    }
    return number, kinds


class RoadFrame:
    """A curvilinear frame along a polyline: ``(x lateral, right-positive; y arc length)``."""

    def __init__(self, polyline: np.ndarray, step: float = _REF_STEP, smooth: float = _REF_SMOOTH):
        p = np.asarray(polyline, np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-6]
        p = p[keep]
        if len(p) < 2:
            raise SchemaError("the reference line (lane 1's left bound) has fewer than 2 points")
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        n = max(2, int(np.ceil(s[-1] / step)) + 1)
        si = np.linspace(0.0, s[-1], n)
        q = np.stack([np.interp(si, s, p[:, 0]), np.interp(si, s, p[:, 1])], -1)
        if smooth > 0 and n > 4:
            q = gaussian_filter1d(q, smooth / (si[1] - si[0]), axis=0, mode="nearest")
            q[0], q[-1] = p[0], p[-1]
        d = np.diff(q, axis=0)
        ln = np.linalg.norm(d, axis=1)
        self.points = q[:-1]  # [K, 2] segment starts
        self.tangent = d / ln[:, None]  # [K, 2]
        self.length = ln  # [K]
        self.s0 = np.r_[0.0, np.cumsum(ln)[:-1]]  # [K]
        heading = np.unwrap(np.arctan2(self.tangent[:, 1], self.tangent[:, 0]))
        self.heading = heading  # [K]
        mid = self.s0 + ln / 2
        self.mid = mid  # [K] arc length of each segment's middle
        kappa = np.gradient(heading, mid) if len(mid) > 1 else np.zeros(1)
        self.kappa = gaussian_filter1d(kappa, smooth / step) if len(kappa) > 4 else kappa

    def heading_at(self, y: np.ndarray) -> np.ndarray:
        """Heading of the line (rad, map frame) at arc lengths ``y``, linear between segments."""
        return np.interp(y, self.mid, self.heading)

    def curvature_at(self, y: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, > 0 bending left) at arc lengths ``y``."""
        return np.interp(y, self.mid, self.kappa)

    def project(self, xy: np.ndarray, chunk: int = 4096):
        """Road coordinates of map points ``xy [N, 2]``: ``(x [N], y [N], segment [N])``."""
        xy = np.asarray(xy, np.float64)
        K = len(self.length)
        xs, ys, ks = [], [], []
        for a in range(0, len(xy), chunk):
            pt = xy[a : a + chunk]
            rel = pt[:, None, :] - self.points[None]  # [n, K, 2]
            u = np.einsum("nkc,kc->nk", rel, self.tangent)  # along each segment
            lo = np.where(np.arange(K) == 0, -np.inf, 0.0)  # ends extended straight
            hi = np.where(np.arange(K) == K - 1, np.inf, self.length)
            uc = np.clip(u, lo, hi)
            foot = self.points[None] + uc[..., None] * self.tangent[None]
            dist = np.linalg.norm(pt[:, None, :] - foot, axis=-1)  # [n, K]
            k = np.argmin(dist, axis=1)
            r = np.arange(len(pt))
            t = self.tangent[k]
            rk = rel[r, k]
            cross = t[:, 0] * rk[:, 1] - t[:, 1] * rk[:, 0]  # > 0: left of the line
            xs.append(-cross)
            ys.append(self.s0[k] + uc[r, k])
            ks.append(k)
        if not xs:
            return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
        return np.concatenate(xs), np.concatenate(ys), np.concatenate(ks)


def reference_line(network, number: dict[int, int]) -> np.ndarray:
    """Lane 1's left bound along its longest successor chain, [K, 2]."""
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}
    lane1 = {lid for lid, n in number.items() if n == 1}
    starts = [lid for lid in lane1 if not (set(lanelets[lid].predecessor) & lane1)] or sorted(lane1)
    best, best_len = None, -1.0
    for st in sorted(starts):
        chain, cur = [st], st
        while True:
            nxt = [s for s in lanelets[cur].successor if s in lane1 and s not in chain]
            if not nxt:
                break
            cur = nxt[0]
            chain.append(cur)
        pts = np.concatenate([lanelets[c].left_vertices for c in chain])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        if length > best_len:
            best, best_len = pts, length
    return best


class Subnetwork:
    """The lanelets of one carriageway, read like a lanelet network (``.lanelets``)."""

    def __init__(self, network, ids):
        self.lanelets = [ll for ll in network.lanelets if ll.lanelet_id in ids]


def _directions(ll) -> tuple[np.ndarray, np.ndarray]:
    """Centre points [K, 2] and unit driving directions [K, 2] of a lanelet's segments."""
    c = np.asarray(ll.center_vertices, np.float64)
    d = np.diff(c, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    ok = n[:, 0] > 1e-9
    return c[:-1][ok], d[ok] / n[ok]


def carriageways(network) -> list[set[int]]:
    """The lanelet ids of each driving direction, the main one first.

    Lanelets joined by a same-direction ``adjacentLeft``/``adjacentRight`` or by a
    ``predecessor``/``successor`` link drive one way together; each such group goes with the
    group of the longest road when it drives the same way there (its segments' directions agree
    with the nearest segments of that road: mean cosine > 0), else with the other carriageway.
    The other carriageway is never a neighbour lane of the first.
    """
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}
    parent = {k: k for k in lanelets}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for lid, ll in lanelets.items():
        links = [s for s in (*ll.successor, *ll.predecessor) if s in lanelets]
        for side in ("left", "right"):
            adj = getattr(ll, f"adj_{side}")
            if adj in lanelets and getattr(ll, f"adj_{side}_same_direction"):
                links.append(adj)
        for other in links:
            parent[find(lid)] = find(other)
    groups: dict[int, set[int]] = {}
    for lid in lanelets:
        groups.setdefault(find(lid), set()).add(lid)

    def length(ids):
        return sum(
            float(np.linalg.norm(np.diff(lanelets[i].center_vertices, axis=0), axis=1).sum())
            for i in ids
        )

    ordered = sorted(groups.values(), key=lambda g: (-length(g), min(g)))
    main = ordered[0]
    pts, dirs = map(np.concatenate, zip(*(_directions(lanelets[i]) for i in sorted(main))))
    same, other = set(main), set()
    for g in ordered[1:]:
        p, d = map(np.concatenate, zip(*(_directions(lanelets[i]) for i in sorted(g))))
        near = np.argmin(np.linalg.norm(p[:, None] - pts[None], axis=-1), axis=1)
        (same if float(np.mean(np.sum(d * dirs[near], axis=1))) > 0 else other).update(g)
    return [same, other] if other else [same]


def ending_lanelets(network) -> frozenset:
    """The lanelets of lanes that end beside a lane that goes on (an on-ramp's acceleration
    lane, a lane dropped at a merge): from each, its successors lead to a lanelet that either
    has no successor while the same-direction lanelet to its left has one, or whose successor
    is also the successor of that left neighbour (the two lanes join). A change out of such a
    lane is a merge (:func:`~arnp_pyro.data.readers.commonroad.read_commonroad` counts them
    apart); a lane that runs to the map's edge beside others does not end."""
    lanelets = {ll.lanelet_id: ll for ll in network.lanelets}

    def left(ll):
        adj = ll.adj_left
        return lanelets.get(adj) if adj is not None and ll.adj_left_same_direction else None

    def ends(ll) -> bool:
        nb = left(ll)
        if nb is None:
            return False
        succ = [s for s in ll.successor if s in lanelets]
        if not succ:
            return any(s in lanelets for s in nb.successor)
        return bool(set(succ) & set(nb.successor))

    end = {lid for lid, ll in lanelets.items() if ends(ll)}
    # a lanelet whose successors (within the lane: successors that are not a left neighbour's
    # successor) lead only to ending lanelets is on that ending lane too
    changed = True
    while changed:
        changed = False
        for lid, ll in lanelets.items():
            succ = [s for s in ll.successor if s in lanelets]
            if lid not in end and succ and all(s in end for s in succ):
                end.add(lid)
                changed = True
    return frozenset(end)
