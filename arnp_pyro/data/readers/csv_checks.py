"""The checks every reader of a CSV recording makes before any work (highD, INTERACTION): the
file and its columns are there, the numeric columns hold numbers, and each vehicle's frames
are in order; each error one line naming the file, the column and the row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from arnp_pyro.data.schema import SchemaError

__all__ = ["check_header", "check_order", "numeric_columns"]


def check_header(path: Path, columns, what: str = "the recording") -> None:
    """``path`` exists and its header has ``columns``."""
    if not path.exists():
        raise SchemaError(f"{path}: no such file ({what} needs it)")
    head = pd.read_csv(path, nrows=0).columns
    missing = [c for c in columns if c not in head]
    if missing:
        raise SchemaError(f"{path}: missing column(s) {missing}")


def numeric_columns(df: pd.DataFrame, path: Path, columns, dtype=np.float64,
                    first_row: int = 0) -> pd.DataFrame:  # fmt: skip
    """``columns`` of ``df`` as ``dtype`` numbers, or the error naming the file row of the first
    value that is not one (``first_row``: the data row of ``df``'s first, from 0)."""
    for c in columns:
        v = pd.to_numeric(df[c], errors="coerce")
        bad = v.isna().to_numpy()
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SchemaError(f"{path}: column {c!r} row {first_row + row + 2}: "
                              f"{df[c].iloc[row]!r} is not a number")  # fmt: skip
        df[c] = v.astype(dtype)
    return df


def check_order(df: pd.DataFrame, path: Path, key: str, column: str, what: str,
                first_row: int = 0) -> None:  # fmt: skip
    """``column`` increasing within each run of rows of one ``key`` (the file's order), or the
    error naming the file row (``first_row``: the data row of ``df``'s first) and the ``what``
    (a vehicle, a track) whose frames are out of order."""
    ids, v = df[key].to_numpy(), df[column].to_numpy()
    bad = (ids[1:] == ids[:-1]) & (v[1:] <= v[:-1])
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 1
        raise SchemaError(f"{path}: column {column!r} row {first_row + row + 2}: frames of "
                          f"{what} {int(ids[row])} out of order")  # fmt: skip
