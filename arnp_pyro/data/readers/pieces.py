"""A vehicle's track cut into scenarios: its runs on the driving lanes, its lane changes held
on both sides, and the pieces between them (the rule every reader of per-vehicle lane numbers
shares: CommonRoad, highD).

``report`` is any object with the counters ``vehicles_off_lanes``, ``pieces_too_short``,
``lane_changes_found``, ``skipped_unstable`` and ``skipped_not_adjacent``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["runs_of", "lane_runs", "held_changes", "track_pieces"]


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def lane_runs(ln: np.ndarray) -> list[tuple[int, int, int]]:
    """``(lane, start, stop)`` of each run of one lane number."""
    edge = np.flatnonzero(np.r_[True, ln[1:] != ln[:-1], True])
    return [(int(ln[edge[i]]), int(edge[i]), int(edge[i + 1])) for i in range(len(edge) - 1)]


def held_changes(ln: np.ndarray, stay: int, report) -> list[tuple[int, int, int]]:
    """``(k, la, lb)`` of each lane change held ``stay`` frames on both sides.

    The lane sequence is read through its *stable* runs (at least ``stay`` frames): a front
    centre that wavers on a marking (2, 3, 2, 3, 3, ...) makes one change, at the first frame
    on the new lane after the last frame of the old lane's stable run. A change whose old or new
    lane is held less than ``stay`` frames at the track's edge is counted as unstable.
    """
    runs = lane_runs(ln)
    stable = [r for r in runs if r[2] - r[1] >= stay]
    out = []
    for (la, _, stop_a), (lb, start_b, _) in zip(stable[:-1], stable[1:], strict=True):
        if la == lb:
            continue  # a wavering that returned to the same lane: no change
        report.lane_changes_found += 1
        if abs(la - lb) != 1:
            report.skipped_not_adjacent += 1
            continue
        k = stop_a + int(np.flatnonzero(ln[stop_a : start_b + 1] == lb)[0])
        out.append((k, la, lb))
    # a change at the track's edge, its old or new lane held less than ``stay`` frames
    edges = [runs[0], runs[-1]] if len(runs) > 1 else []
    for r in edges:
        if r[2] - r[1] < stay:
            report.lane_changes_found += 1
            report.skipped_unstable += 1
    return out


def track_pieces(lane: np.ndarray, on: np.ndarray, stay: int, min_len: int, report):
    """``(start, stop, k, kind, la, lb)`` of each usable piece of one vehicle (row indices).

    The vehicle's longest run on the driving lanes is cut at the midpoints between its changes;
    a piece holds one change (``left`` / ``right``, ``k`` its crossing frame) or none (``keep``,
    ``k`` its middle frame).
    """
    runs = runs_of(on)
    if not runs:
        report.vehicles_off_lanes += 1
        return []
    a, b = max(runs, key=lambda r: r[1] - r[0])
    ln = lane[a:b]
    changes = held_changes(ln, stay, report)
    if not changes:
        if len(lane_runs(ln)) > 1:
            return []  # a lane wavering without a held change is neither a change nor a keep
        if b - a >= min_len:
            return [(a, b, a + (b - a) // 2, "keep", int(ln[0]), int(ln[0]))]
        report.pieces_too_short += 1
        return []
    ks = [k for k, _, _ in changes]
    cuts = [0] + [(ks[i] + ks[i + 1]) // 2 for i in range(len(ks) - 1)] + [b - a]
    out = []
    for i, (k, la, lb) in enumerate(changes):
        lo, hi = cuts[i], cuts[i + 1]
        if hi - lo < min_len:
            report.pieces_too_short += 1
            continue
        out.append((a + lo, a + hi, a + k, "left" if lb < la else "right", la, lb))
    return out
