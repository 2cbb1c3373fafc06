"""A large NGSIM-format trajectory file for the extraction benchmark, written in bounded memory.

A few simulated worlds are rendered as NGSIM rows (:func:`render_worlds_ngsim`) and repeated,
each copy on its own vehicle ids and frame range, until ``rows`` rows are written, chunk by
chunk, in the raw space-separated format that ``arnp ngsim extract`` reads.
"""

from __future__ import annotations

import sys
from pathlib import Path

from arnp_pyro.data import SimConfig
from arnp_pyro.data.readers.ngsim_rows import RAW_COLUMNS
from arnp_pyro.data.simulator import simulate_worlds

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ngsim_fixtures import render_worlds_ngsim  # noqa: E402  (test-only, outside the package)

__all__ = ["write_large_ngsim"]


def write_large_ngsim(path, rows: int, seed: int = 0, n_worlds: int = 8) -> dict:
    """Write ``rows`` rows to ``path``; returns the row count and the copies of the base worlds."""
    cfg = SimConfig(n_scenarios=n_worlds, seed=seed)
    worlds, _ = simulate_worlds(cfg)
    base = render_worlds_ngsim(worlds, cfg).loc[:, list(RAW_COLUMNS)]
    vid_span = int(base["Vehicle_ID"].max()) + 1
    frame_span = int(base["Frame_ID"].max()) + 500
    written, copy = 0, 0
    path = Path(path)
    with open(path, "w") as fh:
        while written < rows:
            chunk = base.iloc[: rows - written].copy()
            chunk["Vehicle_ID"] += copy * vid_span
            chunk["Frame_ID"] += copy * frame_span
            chunk["Global_Time"] += copy * frame_span * 100
            chunk.to_csv(fh, sep=" ", header=False, index=False, float_format="%.3f")
            written += len(chunk)
            copy += 1
    return {"rows": written, "copies": copy, "base_rows": len(base)}
