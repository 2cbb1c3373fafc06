"""NGSIM raw files written from simulated worlds, for the reader's tests and benchmark: the
18 columns of the published layout (feet), each world on its own frame range. Test-only: not
part of the library's API."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.data.readers.ngsim_rows import FT, RAW_COLUMNS
from arnp_pyro.data.schema import LANE_WIDTH
from arnp_pyro.data.simulator import world_states

__all__ = ["write_ngsim_raw", "render_worlds_ngsim"]


def write_ngsim_raw(df: pd.DataFrame, path: str | os.PathLike, header: bool = False) -> None:
    """Write a table with the 18 RAW_COLUMNS (SI units already converted to feet) as NGSIM."""
    missing = [c for c in RAW_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"missing NGSIM column(s) {missing}")
    if header:
        text = df.to_csv(index=False)
    else:
        text = df.loc[:, list(RAW_COLUMNS)].to_csv(
            sep=" ", header=False, index=False, float_format="%.3f"
        )
    atomic_write_bytes(path, text.encode())


def render_worlds_ngsim(worlds, cfg) -> pd.DataFrame:
    """Simulated worlds as one NGSIM raw table (feet), each world on its own frame range."""
    out = []
    vid0 = 1
    for i, (_, w) in enumerate(worlds):
        st = world_states(w, cfg, i)
        steps, n = w.x.shape
        frame0 = 1 + i * (steps + 500)
        lanes = (np.floor(st["x"] / LANE_WIDTH) + 1).astype(np.int64)
        lanes[:, w.ego] = w.lane_ids()[:, w.ego]
        for j in range(n):
            fr = frame0 + np.arange(steps)
            out.append(
                pd.DataFrame(
                    {
                        "Vehicle_ID": vid0 + j,
                        "Frame_ID": fr,
                        "Total_Frames": steps,
                        "Global_Time": fr * 100 + 1_113_433_000_000,
                        "Local_X": st["x"][:, j] / FT,
                        "Local_Y": st["y"][:, j] / FT,
                        "Global_X": st["x"][:, j] / FT,
                        "Global_Y": st["y"][:, j] / FT,
                        "v_Length": w.length[j] / FT,
                        "v_Width": w.width[j] / FT,
                        "v_Class": np.where(w.length[j] > 9, 3, 2),
                        "v_Vel": st["vy"][:, j] / FT,
                        "v_Acc": st["ay"][:, j] / FT,
                        "Lane_ID": lanes[:, j],
                        "Preceding": 0,
                        "Following": 0,
                        "Space_Headway": 0.0,
                        "Time_Headway": 0.0,
                    }
                )
            )
        vid0 += n
    return pd.concat(out, ignore_index=True)
