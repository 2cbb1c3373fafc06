"""Neighbour roles around a lane-changing ego, frame by frame.

One rule, used by the simulator and by the NGSIM reader alike, so that simulated and real
scenarios mean the same thing by "front" or "target_following":

* ``front`` / ``following``: the nearest vehicle ahead / behind the ego in its *original* lane;
* ``target_front`` / ``target_following``: nearest ahead / behind in the *target* lane;
* ``target_alongside``: the target-lane vehicle overlapping the ego longitudinally (nearest).

Positions are front centres (NGSIM ``Local_Y``): a vehicle occupies ``[y - length, y]``.
A vehicle is ahead when its rear is ahead of the ego's front, behind when its front is behind
the ego's rear, and overlapping otherwise. Only vehicles within ``max_range`` metres count.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .schema import NEIGHBOUR_ROLES, ROLES, VALUE_COLUMNS

__all__ = ["FrameIndex", "extract_event"]

_WORLD_COLS = ("x", "y", "vx", "vy", "ax", "ay", "length", "width")


class FrameIndex:
    """Vehicle states of a recording sorted by frame, for fast per-frame look-ups.

    ``vid, frame, lane`` are integer arrays, ``values`` is ``[n_rows, 8]`` in the order of
    ``_WORLD_COLS``.
    """

    def __init__(self, vid, frame, lane, values):
        order = np.lexsort((vid, frame))
        self.vid = np.asarray(vid)[order]
        self.frame = np.asarray(frame)[order]
        self.lane = np.asarray(lane)[order]
        self.values = np.asarray(values, dtype=np.float64)[order]
        self._frames, self._start = np.unique(self.frame, return_index=True)
        self._stop = np.append(self._start[1:], len(self.frame))

    def rows(self, frame: int) -> slice:
        i = np.searchsorted(self._frames, frame)
        if i >= len(self._frames) or self._frames[i] != frame:
            return slice(0, 0)
        return slice(self._start[i], self._stop[i])


def extract_event(
    index: FrameIndex,
    ego_id: int,
    lane_a: int,
    lane_b: int,
    frames: np.ndarray,
    t: np.ndarray,
    scenario_id: str,
    max_range: float = 150.0,
) -> pd.DataFrame:
    """Rows of the six roles at ``frames`` for one lane change (schema columns)."""
    n = len(frames)
    vals = np.zeros((len(ROLES), n, len(_WORLD_COLS)))
    present = np.zeros((len(ROLES), n), bool)
    lanes = np.full((len(ROLES), n), -1, np.int64)
    for k, f in enumerate(frames):
        sl = index.rows(int(f))
        vid = index.vid[sl]
        v = index.values[sl]
        ln = index.lane[sl]
        is_ego = vid == ego_id
        if not is_ego.any():
            raise ValueError(f"ego {ego_id} missing at frame {f}")
        e = np.flatnonzero(is_ego)[0]
        vals[0, k] = v[e]
        present[0, k] = True
        lanes[0, k] = ln[e]
        y_e, len_e = v[e, 1], v[e, 6]
        others = ~is_ego & (np.abs(v[:, 1] - y_e) <= max_range)
        yv, lv = v[:, 1], v[:, 6]
        ahead = (yv - lv) >= y_e
        behind = yv <= (y_e - len_e)
        centre_gap = (yv - lv / 2) - (y_e - len_e / 2)
        for r, role in enumerate(NEIGHBOUR_ROLES, start=1):
            if role == "front":
                m = others & (ln == lane_a) & (centre_gap > 0)
                key = centre_gap
            elif role == "following":
                m = others & (ln == lane_a) & (centre_gap <= 0)
                key = -centre_gap
            elif role == "target_front":
                m = others & (ln == lane_b) & ahead
                key = centre_gap
            elif role == "target_following":
                m = others & (ln == lane_b) & behind
                key = -centre_gap
            else:  # target_alongside
                m = others & (ln == lane_b) & ~ahead & ~behind
                key = np.abs(centre_gap)
            if m.any():
                j = np.flatnonzero(m)[np.argmin(key[m])]
                vals[r, k] = v[j]
                present[r, k] = True
                lanes[r, k] = ln[j]
    out = []
    for r, role in enumerate(ROLES):
        d = {
            "scenario_id": [scenario_id] * n,
            "frame": np.arange(n, dtype=np.int64),
            "t": np.asarray(t, dtype=np.float64),
            "role": [role] * n,
            "present": present[r],
        }
        for c, col in enumerate(VALUE_COLUMNS):
            d[col] = np.where(present[r], vals[r, :, c], 0.0)
        d["lane_id"] = lanes[r]
        out.append(pd.DataFrame(d))
    return pd.concat(out, ignore_index=True)
