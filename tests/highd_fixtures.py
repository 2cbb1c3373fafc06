"""Small highD recordings written from the published column layout (no recording of highD is
in this repository): two carriageways of three lanes, a left change on the lower one, a right
change on the upper one, and vehicles keeping their lanes beside them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

RATE = 25.0
UPPER = (8.0, 11.5, 15.0, 18.5)  # image y of the upper carriageway's markings
LOWER = (21.0, 24.5, 28.0, 31.5)
SECONDS = 16.0
CHANGE_AT = 7.0  # s from the start, the middle of each change's 4 s move
TRACK_EXTRA = ("frontSightDistance", "backSightDistance", "dhw", "thw", "ttc",
               "precedingXVelocity", "precedingId", "followingId", "leftPrecedingId",
               "leftAlongsideId", "leftFollowingId", "rightPrecedingId", "rightAlongsideId",
               "rightFollowingId")  # fmt: skip


def _quintic(s):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def lane_id(y_centre: float) -> int:
    """highD's lane id of a centre at image ``y``: strips between markings from the top, 1
    above the first marking."""
    marks = np.r_[UPPER, LOWER]
    return int(np.searchsorted(marks, y_centre)) + 1


def _vehicle(vid, direction, y_from, y_to, x0, speed, length=4.5, width=1.9):
    """Rows of one vehicle: centre image y moving from ``y_from`` to ``y_to`` over 4 s around
    :data:`CHANGE_AT` (the same for a keep), front at ``x0`` at the start, ``speed`` m/s in its
    direction of travel."""
    t = np.arange(int(SECONDS * RATE)) / RATE
    yc = y_from + (y_to - y_from) * _quintic((t - CHANGE_AT + 2.0) / 4.0)
    vy = np.gradient(yc, t)
    s = 1.0 if direction == 2 else -1.0
    front = x0 + s * speed * t
    x = front - length if direction == 2 else front  # the box's left edge (image x)
    return pd.DataFrame({
        "frame": np.arange(len(t)) + 1, "id": vid, "x": x, "y": yc - width / 2,
        "width": length, "height": width, "xVelocity": s * speed, "yVelocity": vy,
        "xAcceleration": 0.0, "yAcceleration": np.gradient(vy, t),
        **{c: 0.0 for c in TRACK_EXTRA},
        "laneId": [lane_id(v) for v in yc],
    })  # fmt: skip


def vehicles() -> list[tuple[pd.DataFrame, int]]:
    """(rows, driving direction) of every vehicle of the recording."""
    low = [(LOWER[i] + LOWER[i + 1]) / 2 for i in range(3)]  # lanes 1, 2, 3 from the median
    up = [(UPPER[i] + UPPER[i + 1]) / 2 for i in range(3)][::-1]  # lane 1 beside the median
    return [
        (_vehicle(1, 2, low[2], low[1], 100.0, 30.0), 2),  # left change: lane 3 -> 2
        (_vehicle(2, 2, low[1], low[1], 130.0, 30.0), 2),  # ahead of it on lane 2
        (_vehicle(3, 2, low[2], low[2], 70.0, 30.0), 2),  # behind it on lane 3
        (_vehicle(4, 1, up[0], up[1], 400.0, 25.0), 1),  # right change: lane 1 -> 2
        (_vehicle(5, 1, up[1], up[1], 380.0, 25.0), 1),  # ahead of it (smaller x) on lane 2
    ]


def write_recording(folder, rid: str = "01", edit=None) -> Path:
    """Write recording ``rid`` into ``folder``; ``edit(tracks) -> tracks`` changes the tracks
    table before it is written (a corruption, a counterfactual)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    vs = vehicles()
    tracks = pd.concat([v for v, _ in vs], ignore_index=True)
    if edit is not None:
        tracks = edit(tracks)
    tracks.to_csv(folder / f"{rid}_tracks.csv", index=False)
    meta = pd.DataFrame([{
        "id": int(v["id"].iloc[0]), "width": 4.5, "height": 1.9, "initialFrame": 1,
        "finalFrame": len(v), "numFrames": len(v), "class": "Car", "drivingDirection": d,
        "traveledDistance": 0.0, "minXVelocity": 0.0, "maxXVelocity": 0.0, "meanXVelocity": 0.0,
        "minDHW": -1, "minTHW": -1, "minTTC": -1, "numLaneChanges": 0,
    } for v, d in vs])  # fmt: skip
    meta.to_csv(folder / f"{rid}_tracksMeta.csv", index=False)
    rec = pd.DataFrame([{
        "id": int(rid), "frameRate": int(RATE), "locationId": 1, "speedLimit": -1.0,
        "month": "09.2017", "weekDay": "Tue", "startTime": "08:00", "duration": SECONDS,
        "totalDrivenDistance": 0.0, "totalDrivenTime": 0.0, "numVehicles": len(vs),
        "numCars": len(vs), "numTrucks": 0,
        "upperLaneMarkings": ";".join(f"{m:.2f}" for m in UPPER),
        "lowerLaneMarkings": ";".join(f"{m:.2f}" for m in LOWER),
    }])  # fmt: skip
    rec.to_csv(folder / f"{rid}_recordingMeta.csv", index=False)
    return folder
