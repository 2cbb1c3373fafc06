"""Reader of the LC_NGSIM ``.mat`` scenario file (Dong et al.), the paper's data source.

The file holds a MATLAB cell array ``lc_data`` of structs, one per lane change, with fields
``veh_s`` (ego), ``veh_f`` (front), ``veh_r`` (following / rear), ``veh_ft`` and ``veh_rt``
(front and rear on the target lane), ``veh_st`` (alongside on the target lane), each a struct
with ``x`` (lateral, m), ``y`` (longitudinal, m), ``len``, ``wid``, ``v`` (speed) and ``a``
(acceleration) over 200 frames at 10 Hz; an absent neighbour has ``x(1) == 10000`` (read
per frame: frames whose ``x`` is 10000 are absent, so a neighbour that appears or leaves
mid-recording is kept where it is seen). ``points`` holds [start, end] frame indices (1-based,
MATLAB) of the manoeuvre.

The crossing instant is frame ``crossing_index`` (0-based; default 100, the middle of the
-10 s .. +10 s recording). ``x`` is taken to grow to the right like NGSIM's ``Local_X``; pass
``lateral_sign=-1`` for a file with the opposite convention. Velocities and accelerations are
finite differences of the positions; ``v`` and ``a`` are kept as they are only for checking.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .schema import DT, VALUE_COLUMNS, ScenarioSet, SchemaError

__all__ = ["MAT_ROLE_FIELDS", "read_lc_mat", "write_lc_mat"]

MAT_ROLE_FIELDS = {
    "ego": "veh_s",
    "front": "veh_f",
    "following": "veh_r",
    "target_front": "veh_ft",
    "target_alongside": "veh_st",
    "target_following": "veh_rt",
}
_VEH_FIELDS = ("x", "y", "len", "wid", "v", "a")
ABSENT = 10000.0


def _as_list(obj):
    if isinstance(obj, dict):
        return [obj]
    if isinstance(obj, np.ndarray):
        return list(obj.ravel())
    return list(obj)


def read_lc_mat(
    path: str | os.PathLike,
    crossing_index: int = 100,
    lateral_sign: float = 1.0,
    site: str = "ngsim",
    variable: str = "lc_data",
) -> ScenarioSet:
    """Read an LC_NGSIM ``.mat`` file into a :class:`ScenarioSet`."""
    from scipy.io import loadmat

    path = Path(path)
    try:
        mat = loadmat(path, simplify_cells=True)
    except Exception as e:
        raise SchemaError(f"{path}: cannot read as a MATLAB .mat file ({e})") from e
    if variable not in mat:
        found = [k for k in mat if not k.startswith("__")]
        raise SchemaError(f"{path}: no variable {variable!r} (found {found})")
    cells = _as_list(mat[variable])
    frames, rows = [], []
    for i, sc in enumerate(cells):
        where = f"{path}: {variable}{{{i + 1}}}"
        if not isinstance(sc, dict):
            raise SchemaError(f"{where}: not a struct")
        missing = [f for f in MAT_ROLE_FIELDS.values() if f not in sc]
        if missing:
            raise SchemaError(f"{where}: missing field(s) {missing}")
        ego = sc["veh_s"]
        n = len(np.atleast_1d(ego["x"]))
        if not 0 <= crossing_index < n:
            raise SchemaError(f"{where}: crossing_index {crossing_index} outside {n} frames")
        sid = f"lcmat-{path.stem}-{i + 1:05d}"
        fr = np.arange(n)
        t = np.round((fr - crossing_index) * DT, 6)
        for role, fld in MAT_ROLE_FIELDS.items():
            veh = sc[fld]
            if not isinstance(veh, dict):
                raise SchemaError(f"{where}.{fld}: not a struct")
            miss = [f for f in _VEH_FIELDS if f not in veh]
            if miss:
                raise SchemaError(f"{where}.{fld}: missing field(s) {miss}")
            arr = {f: np.atleast_1d(np.asarray(veh[f], dtype=float)).ravel() for f in _VEH_FIELDS}
            x = arr["x"]
            absent = len(x) == 0 or bool((x == ABSENT).all())
            d = {"scenario_id": sid, "frame": fr, "t": t, "role": role}
            if absent:
                if role == "ego":
                    raise SchemaError(f"{where}.veh_s: the ego is marked absent")
                d["present"] = np.zeros(n, bool)
                for c in VALUE_COLUMNS:
                    d[c] = np.zeros(n)
            else:
                for f in ("x", "y"):
                    if len(arr[f]) != n:
                        raise SchemaError(f"{where}.{fld}.{f}: {len(arr[f])} frames, ego has {n}")
                    if not np.isfinite(arr[f]).all():
                        k = int(np.flatnonzero(~np.isfinite(arr[f]))[0])
                        raise SchemaError(f"{where}.{fld}.{f}({k + 1}): not finite")
                pres = arr["x"] != ABSENT  # a neighbour may appear or leave mid-recording
                xs = np.where(pres, arr["x"] * lateral_sign, np.nan)
                ys = np.where(pres, arr["y"], np.nan)
                vx = np.gradient(pd.Series(xs).interpolate(limit_direction="both").to_numpy(), DT)
                vy = np.gradient(pd.Series(ys).interpolate(limit_direction="both").to_numpy(), DT)
                d["present"] = pres
                d["x"] = np.where(pres, xs, 0.0)
                d["y"] = np.where(pres, ys, 0.0)
                d["vx"] = np.where(pres, vx, 0.0)
                d["vy"] = np.where(pres, vy, 0.0)
                d["ax"] = np.where(pres, np.gradient(vx, DT), 0.0)
                d["ay"] = np.where(pres, np.gradient(vy, DT), 0.0)
                d["length"] = np.where(pres, np.resize(arr["len"], n), 0.0)
                d["width"] = np.where(pres, np.resize(arr["wid"], n), 0.0)
            d["lane_id"] = np.full(n, -1)
            frames.append(pd.DataFrame(d))
        ex = frames[-6]["x"].to_numpy()
        shift = ex[-10:].mean() - ex[:10].mean()
        pts = np.atleast_1d(sc.get("points", [np.nan, np.nan])).astype(float)
        rows.append(
            {
                "scenario_id": sid,
                "direction": "left" if shift < 0 else "right",
                "source": "lc-ngsim-mat",
                "site": site,
                "split": "",
                "maneuver_start_t": (pts[0] - 1 - crossing_index) * DT if len(pts) > 1 else np.nan,
                "maneuver_end_t": (pts[1] - 1 - crossing_index) * DT if len(pts) > 1 else np.nan,
            }
        )
    if not rows:
        raise SchemaError(f"{path}: {variable} is empty")
    meta = {
        "reader": "lc_mat",
        "file": str(path),
        "crossing_index": crossing_index,
        "lateral_sign": lateral_sign,
    }
    return ScenarioSet(pd.concat(frames, ignore_index=True), pd.DataFrame(rows), meta, str(path))


def write_lc_mat(sset: ScenarioSet, path: str | os.PathLike, crossing_index: int = 100) -> None:
    """Write a scenario set in the LC_NGSIM schema (200 frames around each crossing)."""
    from scipy.io import savemat

    cells = []
    f = sset.frames
    for sid in sset.scenarios["scenario_id"]:
        g = f[f["scenario_id"] == sid]
        ego = g[g["role"] == "ego"]
        k0 = int(np.argmin(np.abs(ego["t"].to_numpy())))
        sel = slice(k0 - crossing_index, k0 - crossing_index + 200)
        if k0 - crossing_index < 0 or k0 - crossing_index + 200 > len(ego):
            raise ValueError(f"scenario {sid}: not enough frames around the crossing for 200")
        sc = {}
        for role, fld in MAT_ROLE_FIELDS.items():
            r = g[g["role"] == role].iloc[sel]
            pres = r["present"].to_numpy()
            veh = {
                "x": np.where(pres, r["x"], ABSENT),
                "y": np.where(pres, r["y"], ABSENT),
                "len": r["length"].to_numpy(),
                "wid": r["width"].to_numpy(),
                "v": np.hypot(r["vx"], r["vy"]).to_numpy(),
                "a": r["ay"].to_numpy(),
            }
            sc[fld] = veh
        sc["points"] = np.array([crossing_index - 30 + 1, crossing_index + 30 + 1], dtype=float)
        cells.append(sc)
    arr = np.empty((1, len(cells)), dtype=object)
    for i, c in enumerate(cells):
        arr[0, i] = c
    savemat(path, {"lc_data": arr})
