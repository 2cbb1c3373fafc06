"""Reader of the LC_NGSIM ``.mat`` scenario file (Dong et al.), the paper's data source.

The file holds a MATLAB cell array ``lc_data`` of structs, one per lane change, with fields
``veh_s`` (ego), ``veh_f`` (front), ``veh_r`` (following / rear), ``veh_ft`` and ``veh_rt``
(front and rear on the target lane), ``veh_st`` (alongside on the target lane), each a struct
with ``x`` (lateral, m), ``y`` (longitudinal, m), ``len``, ``wid``, ``v`` (speed) and ``a``
(acceleration) over 200 frames at 10 Hz; an absent neighbour has ``x(1) == 10000`` (read
per frame: frames whose ``x`` is 10000 are absent, so a neighbour that appears or leaves
mid-recording is kept where it is seen). ``points`` holds [start, end] frame indices (1-based,
MATLAB) of the manoeuvre.

The data set chose these five vehicles itself, from the lane the ego will enter, so they are used
as given: each becomes an agent track carrying its ``fixed_role``, the ``paper`` protocol follows
them, and ``causal`` is refused (a side grid cannot be built from them without the future).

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

from arnp_pyro.data.scenario_set import ScenarioSet
from arnp_pyro.data.schema import DT, SchemaError, causal_diff, scenario_row

from ..neighbours import PAPER_ROLES, SLOTS, lane_change_roles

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
        ego_x = None
        for agent, (role, fld) in enumerate(MAT_ROLE_FIELDS.items()):
            veh = sc[fld]
            if not isinstance(veh, dict):
                raise SchemaError(f"{where}.{fld}: not a struct")
            miss = [f for f in _VEH_FIELDS if f not in veh]
            if miss:
                raise SchemaError(f"{where}.{fld}: missing field(s) {miss}")
            arr = {f: np.atleast_1d(np.asarray(veh[f], dtype=float)).ravel() for f in _VEH_FIELDS}
            x = arr["x"]
            if len(x) == 0 or bool((x == ABSENT).all()):
                if role == "ego":
                    raise SchemaError(f"{where}.veh_s: the ego is marked absent")
                continue
            for f in ("x", "y"):
                if len(arr[f]) != n:
                    raise SchemaError(f"{where}.{fld}.{f}: {len(arr[f])} frames, ego has {n}")
                if not np.isfinite(arr[f]).all():
                    k = int(np.flatnonzero(~np.isfinite(arr[f]))[0])
                    raise SchemaError(f"{where}.{fld}.{f}({k + 1}): not finite")
            pres = arr["x"] != ABSENT  # a neighbour may appear or leave mid-recording
            for f in _VEH_FIELDS:  # sizes, speeds, accelerations: finite where present
                full = np.resize(arr[f], n) if len(arr[f]) else np.zeros(n)
                bad = pres & ~np.isfinite(full)
                if bad.any():
                    k = int(np.flatnonzero(bad)[0])
                    raise SchemaError(f"{where}.{fld}.{f}({k + 1}): not finite")
            xs, ys = arr["x"][pres] * lateral_sign, arr["y"][pres]
            vx, vy = causal_diff(xs), causal_diff(ys)
            d = {
                "scenario_id": sid,
                "agent_id": agent,
                "is_ego": role == "ego",
                "frame": fr[pres],
                "t": t[pres],
                "x": xs,
                "y": ys,
                "vx": vx,
                "vy": vy,
                "ax": causal_diff(vx),
                "ay": causal_diff(vy),
                "length": np.resize(arr["len"], n)[pres],
                "width": np.resize(arr["wid"], n)[pres],
                "lane_id": -1,
                "fixed_role": "" if role == "ego" else role,
            }
            if role == "ego":
                ego_x = xs
            frames.append(pd.DataFrame(d))
        shift = ego_x[-10:].mean() - ego_x[:10].mean()
        pts = np.atleast_1d(sc.get("points", [np.nan, np.nan])).astype(float)
        rows.append(
            scenario_row(
                sid,
                "left" if shift < 0 else "right",
                "lc-ngsim-mat",
                site,
                maneuver_start_t=(pts[0] - 1 - crossing_index) * DT if len(pts) > 1 else np.nan,
                maneuver_end_t=(pts[1] - 1 - crossing_index) * DT if len(pts) > 1 else np.nan,
            )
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


def _role_tracks(sset: ScenarioSet, sid: str, frame: int) -> dict[str, pd.DataFrame]:
    """The LC_NGSIM vehicles of a scenario: its fixed roles, or those chosen at ``frame``."""
    g = sset.tracks[sset.tracks["scenario_id"] == sid]
    out = {"ego": g[g["is_ego"]]}
    others = g[~g["is_ego"]]
    if sset.fixed_roles:
        for role in PAPER_ROLES:
            out[role] = others[others["fixed_role"] == role]
        return out
    sc = sset.scenarios.set_index("scenario_id").loc[sid]
    at = others[others["frame"] == frame]
    e = out["ego"][out["ego"]["frame"] == frame]
    if len(at) == 0 or sc["kind"] == "keep":
        return out
    slots = lane_change_roles(
        e["y"].to_numpy(),
        e["length"].to_numpy(),
        int(sc["origin_lane"]),
        int(sc["target_lane"]),
        at["y"].to_numpy()[None],
        at["length"].to_numpy()[None],
        at["lane_id"].to_numpy()[None],
        np.ones((1, len(at)), bool),
    )[0]
    side = "left" if sc["kind"] == "left" else "right"
    for role, slot in zip(
        PAPER_ROLES,
        ("front", "following", f"{side}_front", f"{side}_alongside", f"{side}_following"),
        strict=True,
    ):
        j = slots[SLOTS.index(slot)]
        if j >= 0:
            aid = at["agent_id"].to_numpy()[j]
            out[role] = others[others["agent_id"] == aid]
    return out


def write_lc_mat(sset: ScenarioSet, path: str | os.PathLike, crossing_index: int = 100) -> None:
    """Write a scenario set in the LC_NGSIM schema (200 frames around each crossing; the five
    vehicles are the set's fixed roles, or those chosen at the crossing)."""
    from scipy.io import savemat

    cells = []
    for sid in sset.scenarios["scenario_id"]:
        ego = sset.tracks[(sset.tracks["scenario_id"] == sid) & sset.tracks["is_ego"]]
        k0 = int(np.argmin(np.abs(ego["t"].to_numpy())))
        if k0 - crossing_index < 0 or k0 - crossing_index + 200 > len(ego):
            raise ValueError(f"scenario {sid}: not enough frames around the crossing for 200")
        frames = ego["frame"].to_numpy()[k0 - crossing_index : k0 - crossing_index + 200]
        roles = _role_tracks(sset, sid, int(ego["frame"].to_numpy()[k0]))
        sc = {}
        for role, fld in MAT_ROLE_FIELDS.items():
            r = roles.get(role)
            r = (r if r is not None else ego.iloc[:0]).set_index("frame").reindex(frames)
            pres = r["x"].notna().to_numpy()
            sc[fld] = {
                "x": np.where(pres, r["x"], ABSENT),
                "y": np.where(pres, r["y"], ABSENT),
                "len": np.where(pres, r["length"], 0.0),
                "wid": np.where(pres, r["width"], 0.0),
                "v": np.where(pres, np.hypot(r["vx"], r["vy"]), 0.0),
                "a": np.where(pres, r["ay"], 0.0),
            }
        sc["points"] = np.array([crossing_index - 30 + 1, crossing_index + 30 + 1], dtype=float)
        cells.append(sc)
    arr = np.empty((1, len(cells)), dtype=object)
    for i, c in enumerate(cells):
        arr[0, i] = c
    savemat(path, {"lc_data": arr})
