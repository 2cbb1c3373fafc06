"""A large highD-format recording for the import benchmark, written in bounded memory.

The fixture's vehicles (``tests/highd_fixtures.py``: both carriageways, a change each way and
vehicles beside them, 16 s at 25 Hz) are repeated, each copy on its own vehicle ids and 4 s
later than the one before (so copies share the road, 120 m apart), chunk by chunk, until the
tracks file reaches ``target_mb``; the tracks meta and recording meta follow the published
layout.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from highd_fixtures import RATE, write_recording  # noqa: E402  (test-only, outside the package)

__all__ = ["write_large_highd"]


def write_large_highd(folder, target_mb: float, rid: str = "01") -> dict:
    """Write recording ``rid`` of about ``target_mb`` MB of tracks into ``folder``; returns its
    rows, vehicles and size."""
    folder = Path(folder)
    write_recording(folder, rid)  # the base recording's three files
    base = pd.read_csv(folder / f"{rid}_tracks.csv")
    meta = pd.read_csv(folder / f"{rid}_tracksMeta.csv")
    n_base, shift = int(base["id"].max()), int(4 * RATE)
    path = folder / f"{rid}_tracks.csv"
    copies, rows, metas = 0, 0, []
    with open(path, "w") as fh:
        while path.stat().st_size < target_mb * 2**20 or copies == 0:
            chunk = base.copy()
            chunk["id"] += copies * n_base
            chunk["frame"] += copies * shift
            chunk.to_csv(fh, header=copies == 0, index=False, float_format="%.3f")
            fh.flush()
            m = meta.copy()
            m["id"] += copies * n_base
            m["initialFrame"] += copies * shift
            m["finalFrame"] += copies * shift
            metas.append(m)
            copies += 1
            rows += len(chunk)
    # highD's files are sorted by vehicle id, then frame
    pd.concat(metas, ignore_index=True).to_csv(folder / f"{rid}_tracksMeta.csv", index=False)
    return {"rows": rows, "vehicles": copies * n_base, "file_mb": path.stat().st_size / 2**20}
