"""A simulated world as rows of the agent-track schema: optional measurement noise, causal
differences for velocities and accelerations, the scenario row.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..schema import (
    DT,
    causal_diff,
    scenario_row,
)
from .config import REGIMES, SimConfig, World


def _add_noise(x, rng, sd):
    """AR(1)-correlated tracking noise along time (axis 0)."""
    e = np.zeros_like(x)
    rho = 0.8
    w = rng.normal(size=x.shape) * sd * np.sqrt(1 - rho**2)
    e[0] = rng.normal(size=x.shape[1:]) * sd
    for k in range(1, len(x)):
        e[k] = rho * e[k - 1] + w[k]
    return x + e


def world_states(world: World, cfg: SimConfig, index: int) -> dict[str, np.ndarray]:
    """x, y, vx, vy, ax, ay of every vehicle [steps, n] (noise added when configured).

    Rates are backward differences: nothing at a frame depends on a later frame.
    """
    x, y = world.x, world.y
    vx = causal_diff(x)
    ax = causal_diff(vx)
    vy, ay = world.v, world.a
    if cfg.noise:
        rng = np.random.default_rng([cfg.seed, index, 10_000])
        x = _add_noise(x, rng, cfg.noise_x_sd)
        y = _add_noise(y, rng, cfg.noise_y_sd)
        vx, vy = causal_diff(x), causal_diff(y)
        ax, ay = causal_diff(vx), causal_diff(vy)
    return {"x": x, "y": y, "vx": vx, "vy": vy, "ax": ax, "ay": ay}


def track_columns(world: World, cfg: SimConfig, index: int, sid: str) -> dict:
    """The columns (schema version 2) of one world's -before..+after window, as arrays."""
    st = world_states(world, cfg, index)
    steps, n = world.x.shape
    before = int(round(cfg.before_s / DT))
    after = int(round(cfg.after_s / DT))
    k = np.arange(world.crossing_step - before, world.crossing_step + after + 1)
    lanes = (np.floor(st["x"][k] / world.lane_width) + 1).astype(np.int64)
    lanes[:, world.ego] = world.lane_ids()[k, world.ego]  # the crossing from the true position
    K = len(k)
    d = {
        "scenario_id": np.full(K * n, sid, dtype=object),
        "agent_id": np.repeat(np.arange(n), K),
        "is_ego": np.repeat(np.arange(n) == world.ego, K),
        "frame": np.tile(k, n).astype(np.int64),
        "t": np.tile(np.round((k - world.crossing_step) * DT, 6), n),
    }
    for c in ("x", "y", "vx", "vy", "ax", "ay"):
        d[c] = st[c][k].T.ravel()
    d["length"] = np.repeat(world.length, K)
    d["width"] = np.repeat(world.width, K)
    d["lane_id"] = lanes.T.ravel()
    return d


def world_tracks(world: World, cfg: SimConfig, index: int, sid: str) -> pd.DataFrame:
    """The tracks (schema version 2) of one world's -before..+after window."""
    return pd.DataFrame(track_columns(world, cfg, index, sid))


def world_scenario_row(sid: str, w: World, cfg: SimConfig) -> dict:
    """The scenarios-table row of one world."""
    return scenario_row(
        sid,
        w.kind,
        "simulator",
        REGIMES[cfg.regime].site,
        origin_lane=w.lane_a,
        target_lane=w.lane_b,
        lane_x0=0.0,
        lane_width=cfg.lane_width,
        n_lanes=w.n_lanes,
        lc_duration_s=w.duration if w.kind != "keep" else np.nan,
        reaction=w.info["style"],
        maneuver_start_t=(
            (w.start_step - w.crossing_step) * DT if w.start_step is not None else np.nan
        ),
        intention_t=w.info["intention_s"] - w.crossing_step * DT,
        aborted_attempt=w.info["aborted_attempt"],
        two_phase=w.info["two_phase"],
        abandoned=w.info["abandoned"],
    )
