"""Neighbour slots around the ego, computed from vehicle states (never stored in the data).

Eight slots, one vehicle each (or none):

* ``front`` / ``following``: nearest ahead / behind on the ego's own lane;
* ``left_front``, ``left_alongside``, ``left_following`` and the same on the right: on the
  adjacent lane, the nearest vehicle whose rear is ahead of the ego's front, the nearest one
  overlapping the ego longitudinally, and the nearest one whose front is behind the ego's rear.

Two rules fill them (:mod:`arnp_pyro.data.tasks` chooses by protocol):

* :func:`side_grid` (protocol ``causal``): at every frame, from that frame's states alone, with
  the ego's *current* lane as "own" and its neighbours on either side. Nothing names the lane the
  ego will enter.
* :func:`lane_change_roles` (protocol ``paper``): the LC_NGSIM roles of Dong et al. (front and
  following on the *origin* lane, front / alongside / following on the *target* lane), chosen from
  the states of one frame (t0); the target lane's roles occupy the slots of the side it is on.

Positions are front centres (NGSIM ``Local_Y``): a vehicle occupies ``[y - length, y]``. Only
vehicles within ``max_range`` metres count.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "SLOTS",
    "PAPER_ROLES",
    "side_grid",
    "lane_change_roles",
    "fixed_role_slots",
    "lane_of",
]

SLOTS = (
    "front",
    "following",
    "left_front",
    "left_alongside",
    "left_following",
    "right_front",
    "right_alongside",
    "right_following",
)
PAPER_ROLES = ("front", "following", "target_front", "target_alongside", "target_following")


def lane_of(x: np.ndarray, lane_x0: float, lane_width: float) -> np.ndarray:
    """Lane number (1 = leftmost) of lateral positions on straight lanes."""
    return (np.floor((np.asarray(x) - lane_x0) / lane_width) + 1).astype(np.int64)


def _nearest(mask: np.ndarray, key: np.ndarray) -> np.ndarray:
    """Index along the last axis of the smallest ``key`` where ``mask`` holds, else -1."""
    k = np.where(mask, key, np.inf)
    j = np.argmin(k, axis=-1)
    return np.where(np.isfinite(np.take_along_axis(k, j[..., None], -1)[..., 0]), j, -1)


def _fill(ego_y, ego_len, y, length, lane, present, own, side_lanes, max_range) -> np.ndarray:
    """Slots [T, 8] (agent column or -1) for per-frame own lane ``own`` [T] and side lanes
    ``side_lanes = (left [T], right [T])`` (-1 where that side has no lane to look at)."""
    ey, el = ego_y[:, None], ego_len[:, None]  # [T, 1]
    near = present & (np.abs(y - ey) <= max_range)  # [T, A]
    ahead = (y - length) >= ey
    behind = y <= (ey - el)
    gap = (y - length / 2) - (ey - el / 2)  # centre to centre, > 0 ahead
    out = np.full((len(ego_y), len(SLOTS)), -1, np.int64)
    on = near & (lane == own[:, None]) & (own[:, None] >= 0)
    out[:, 0] = _nearest(on & (gap > 0), gap)
    out[:, 1] = _nearest(on & (gap <= 0), -gap)
    for s, side in enumerate(side_lanes):
        on = near & (lane == side[:, None]) & (side[:, None] >= 0)
        out[:, 2 + 3 * s] = _nearest(on & ahead, gap)
        out[:, 3 + 3 * s] = _nearest(on & ~ahead & ~behind, np.abs(gap))
        out[:, 4 + 3 * s] = _nearest(on & behind, -gap)
    return out


def side_grid(ego_y, ego_len, ego_lane, y, length, lane, present, max_range=150.0) -> np.ndarray:
    """The ``causal`` slots [T, 8] at every frame from that frame's states only.

    ``ego_y, ego_len, ego_lane``: [T]; ``y, length, lane, present``: [T, A] of the other agents.
    """
    ego_lane = np.asarray(ego_lane)
    own = np.where(ego_lane >= 1, ego_lane, -1)
    left = np.where(own >= 2, own - 1, -1)
    right = np.where(own >= 1, own + 1, -1)
    return _fill(ego_y, ego_len, y, length, lane, present, own, (left, right), max_range)


def lane_change_roles(
    ego_y, ego_len, origin_lane: int, target_lane: int, y, length, lane, present, max_range=150.0
) -> np.ndarray:
    """The ``paper`` slots [T, 8] as they would be chosen at each frame (the task builder takes
    the row of t0 and follows those vehicles): origin-lane front/following, target-lane roles in
    the slots of the target's side, the other side empty."""
    T = len(ego_y)
    own = np.full(T, origin_lane)
    tgt = np.full(T, target_lane)
    none = np.full(T, -1)
    sides = (tgt, none) if target_lane < origin_lane else (none, tgt)
    return _fill(ego_y, ego_len, y, length, lane, present, own, sides, max_range)


def fixed_role_slots(roles: list[str], kind: str) -> np.ndarray:
    """Slots [8] of agents whose role a data set fixed (``roles[j]`` of agent column ``j``)."""
    side = "left" if kind == "left" else "right"
    name = {
        "front": "front",
        "following": "following",
        "target_front": f"{side}_front",
        "target_alongside": f"{side}_alongside",
        "target_following": f"{side}_following",
    }
    out = np.full(len(SLOTS), -1, np.int64)
    for j, r in enumerate(roles):
        if r in name:
            out[SLOTS.index(name[r])] = j
    return out
