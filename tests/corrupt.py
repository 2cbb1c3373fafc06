"""Corrupted input files for every reader, and the rule each outcome is judged by.

Used by ``tests/test_fuzz_readers.py`` (hypothesis picks the corruptions) and runnable as a
campaign that prints the tally quoted in the README's Reliability section::

    python tests/corrupt.py --trials 400 --seed 0

Start: a valid file of one format (raw NGSIM whitespace, NGSIM CSV with a header, ego-kinematics
CSV, LC_NGSIM ``.mat``, the project's Parquet set), written from a small simulation. Corruption:
one or more operations on its table (dropped or renamed columns, NaN, inf, text and huge values
in numeric columns, duplicated and conflicting rows, shuffled rows, a feet/metre mix-up, one-frame
vehicles, a single vehicle and so no neighbours) or on its bytes (a truncated last line, an empty
file). Outcome, through ``load_any`` and then the task builder:

* ``error``: a :class:`~arnp_pyro.data.SchemaError` (or a ``ValueError`` raised by this project's
  own code) whose message names the file: what a user should get;
* ``read``: a scenario set whose numeric columns are all finite and whose tasks' tensors are
  finite (changes the corruption made are dropped and counted by the reader, or harmless);
* ``bad``: anything else (a traceback from inside pandas, numpy, scipy or torch; a NaN reaching a
  tensor; an error that does not say which file). The goal is zero.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

FORMATS = ("ngsim_txt", "ngsim_csv", "kinematics", "mat", "parquet")
TABLE_OPS = (
    "drop_column",
    "rename_column",
    "nan_cell",
    "inf_cell",
    "text_cell",
    "huge_cell",
    "negative_cell",
    "duplicate_rows",
    "conflicting_rows",
    "shuffle_rows",
    "feet_metre_mixup",
    "one_frame_vehicles",
    "single_vehicle",
    "empty_table",
)
BYTE_OPS = ("truncate_last_line", "empty_file", "binary_garbage")
OPS = TABLE_OPS + BYTE_OPS

_BASE: dict = {}


def _base_sim():
    if "sim" not in _BASE:
        from arnp_pyro.data import simulate
        from arnp_pyro.data.simulator import SimConfig, simulate_worlds

        cfg = SimConfig(n_scenarios=3, seed=21)
        worlds, _ = simulate_worlds(cfg)
        from ngsim_fixtures import render_worlds_ngsim

        _BASE["raw"] = render_worlds_ngsim(worlds, cfg)
        _BASE["sim"] = simulate(n_scenarios=3, seed=21)
    return _BASE["sim"], _BASE["raw"]


def base_table(fmt: str) -> pd.DataFrame:
    """The valid table a format's file is written from."""
    sim, raw = _base_sim()
    if fmt in ("ngsim_txt", "ngsim_csv"):
        return raw.copy()
    if fmt == "kinematics":
        e = sim.ego
        return pd.DataFrame(
            {
                "veh_id": pd.factorize(e["scenario_id"])[0] + 1,
                "target_vel_x": e["vx"].to_numpy(),
                "target_vel_y": e["vy"].to_numpy(),
                "target_acc_x": e["ax"].to_numpy(),
                "target_acc_y": e["ay"].to_numpy(),
            }
        )
    if fmt in ("mat", "parquet"):
        return sim.tracks.copy()
    raise ValueError(fmt)


def _numeric_columns(df):
    return [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c]) and df[c].dtype != bool]


def corrupt_table(df: pd.DataFrame, op: str, rng: random.Random) -> pd.DataFrame:
    """Apply ``op`` (``name`` or ``name:column`` to choose the column) to a copy of ``df``."""
    df = df.copy()
    n = len(df)
    op, _, chosen = op.partition(":")
    num = _numeric_columns(df)
    col = chosen or (rng.choice(num) if num else None)
    row = rng.randrange(n) if n else 0
    idcol = next((c for c in ("Vehicle_ID", "veh_id", "agent_id") if c in df.columns), None)
    if n == 0 and op not in ("drop_column", "rename_column"):
        return df
    if op == "drop_column":
        return df.drop(columns=[rng.choice(list(df.columns))])
    if op == "rename_column":
        c = rng.choice(list(df.columns))
        return df.rename(columns={c: c + "_x"})
    if op in ("nan_cell", "inf_cell", "huge_cell", "negative_cell") and col is not None:
        df[col] = df[col].astype(float)
        value = {"nan_cell": np.nan, "inf_cell": rng.choice([np.inf, -np.inf]), "huge_cell": 1e30}
        df.loc[df.index[row], col] = value.get(op, -abs(df[col].iloc[row]) - 1e4)
        return df
    if op == "text_cell" and col is not None:
        df[col] = df[col].astype(object)
        df.loc[df.index[row], col] = rng.choice(["abc", "1,5", "", "--"])
        return df
    if op == "duplicate_rows":
        return pd.concat([df, df.sample(n=max(1, n // 20), random_state=rng.randrange(9999))])
    if op == "conflicting_rows" and col is not None:
        extra = df.sample(n=max(1, n // 50), random_state=rng.randrange(9999)).copy()
        extra[col] = extra[col].astype(float) + 3.7
        return pd.concat([df, extra])
    if op == "shuffle_rows":
        return df.sample(frac=1.0, random_state=rng.randrange(9999))
    if op == "feet_metre_mixup":
        cols = [c for c in df.columns if c in ("Local_X", "Local_Y", "v_Length", "v_Width", "x",
                                               "y", "length", "width", "target_vel_y")]  # fmt: skip
        for c in cols:
            if pd.api.types.is_numeric_dtype(df[c]):  # a text cell already there stays text
                df[c] = df[c] * rng.choice([0.3048, 1 / 0.3048])
        return df
    if op == "one_frame_vehicles" and idcol is not None:
        return df.groupby(idcol, sort=False).head(1)
    if op == "single_vehicle" and idcol is not None:
        return df[df[idcol] == df[idcol].iloc[row]]
    if op == "empty_table":
        return df.iloc[:0]
    return df


def write(fmt: str, df: pd.DataFrame, path: Path) -> Path:
    """Write ``df`` in format ``fmt`` under ``path`` (a folder); return the file to read."""
    path.mkdir(parents=True, exist_ok=True)
    if fmt == "ngsim_txt":
        out = path / "trajectories-0400-0415.txt"
        out.write_text(df.to_csv(sep=" ", header=False, index=False, na_rep="nan"))
        return out
    if fmt == "ngsim_csv":
        out = path / "trajectories-i80.csv"
        df.to_csv(out, index=False)
        return out
    if fmt == "kinematics":
        out = path / "leftlc_fuzz.csv"
        df.to_csv(out, index=False)
        return out
    if fmt == "mat":
        return _write_mat(df, path / "lc_fuzz.mat")
    if fmt == "parquet":
        sim, _ = _base_sim()
        out = path / "set"
        out.mkdir(exist_ok=True)
        mixed = [c for c in df.columns if df[c].dtype == object]
        df = df.astype({c: str for c in mixed})  # text in a number column: a string column
        df.to_parquet(out / "tracks.parquet", index=False)
        sim.scenarios.to_parquet(out / "scenarios.parquet", index=False)
        (out / "meta.json").write_text(json.dumps(sim.meta, default=str))
        return out
    raise ValueError(fmt)


def _write_mat(tracks: pd.DataFrame, out: Path) -> Path:
    """The LC_NGSIM cells of ``tracks`` (ego and up to five neighbours per scenario), with the
    corrupted values carried into the arrays as they are."""
    from scipy.io import savemat

    from arnp_pyro.data.readers.lcmat import ABSENT, MAT_ROLE_FIELDS

    fields = list(MAT_ROLE_FIELDS.values())
    cells = []
    need = ("scenario_id", "agent_id", "is_ego", "frame")
    if any(c not in tracks.columns for c in need) or tracks.empty:
        savemat(out, {"lc_data": np.empty((1, 0), dtype=object)})
        return out
    for _, g in tracks.groupby("scenario_id", sort=False):
        ego_mask = g["is_ego"].astype(bool)
        frames = np.sort(g.loc[ego_mask, "frame"].unique())[:200]
        agents = [g.loc[ego_mask, "agent_id"].iloc[0]] if ego_mask.any() else []
        agents += [a for a in g["agent_id"].unique() if a not in agents][: len(fields) - 1]
        sc = {}
        for fld, a in zip(fields, agents + [None] * (len(fields) - len(agents)), strict=True):
            r = g[g["agent_id"] == a].drop_duplicates("frame").set_index("frame")
            r = r.reindex(frames)

            def arr(c, fill, r=r):
                if c not in r.columns:
                    return np.full(len(r), fill)
                return pd.to_numeric(r[c], errors="coerce").fillna(fill).to_numpy(float)

            names = {"x": ("x", ABSENT), "y": ("y", ABSENT), "len": ("length", 0.0),
                     "wid": ("width", 0.0), "v": ("vy", 0.0), "a": ("ay", 0.0)}  # fmt: skip
            sc[fld] = {k: arr(c, fill) for k, (c, fill) in names.items()}
        sc["points"] = np.array([71.0, 131.0])
        cells.append(sc)
    arr = np.empty((1, len(cells)), dtype=object)
    for i, c in enumerate(cells):
        arr[0, i] = c
    savemat(out, {"lc_data": arr})
    return out


def corrupt_bytes(file: Path, op: str, rng: random.Random) -> None:
    if file.is_dir():
        file = file / "tracks.parquet"
    data = file.read_bytes()
    if op == "truncate_last_line":
        cut = rng.randrange(max(1, len(data) // 2), max(2, len(data)))
        file.write_bytes(data[:cut])
    elif op == "empty_file":
        file.write_bytes(b"")
    elif op == "binary_garbage":
        k = rng.randrange(len(data)) if data else 0
        file.write_bytes(data[:k] + bytes(rng.randrange(256) for _ in range(64)) + data[k + 64 :])


def make_case(fmt: str, ops: list[str], seed: int, folder: Path) -> Path:
    """Write a corrupted file of format ``fmt`` into ``folder``; return what ``load_any`` reads."""
    rng = random.Random(seed)
    df = base_table(fmt)
    for op in ops:
        if op.partition(":")[0] in TABLE_OPS:
            df = corrupt_table(df, op, rng)
    target = write(fmt, df, folder)
    for op in ops:
        if op in BYTE_OPS:
            corrupt_bytes(target, op, rng)
    return target


def _raised_by_project(exc: BaseException) -> bool:
    tb = traceback.extract_tb(exc.__traceback__)
    return bool(tb) and "site-packages" not in tb[-1].filename and str(ROOT) in tb[-1].filename


def judge(target: Path) -> tuple[str, str]:
    """(outcome, detail) of reading ``target`` and building its tasks: see the module doc."""
    import torch

    from arnp_pyro.data import SchemaError, TaskConfig, TaskSet, load_any

    name = target.name
    try:
        sset = load_any(target)
    except (SchemaError, ValueError) as e:
        named = name in str(e) or str(target) in str(e)
        ok = named and (isinstance(e, SchemaError) or _raised_by_project(e))
        return ("error" if ok else "bad"), f"{type(e).__name__}: {e}"
    except Exception as e:  # noqa: BLE001 - what the campaign is looking for
        return "bad", f"{type(e).__name__} from {traceback.extract_tb(e.__traceback__)[-1]}: {e}"
    num = sset.tracks.select_dtypes("number")
    if not np.isfinite(num.to_numpy(dtype=float)).all():
        return "bad", "a non-finite value in the tracks read"
    lc = sset.where(kind=("left", "right")) if len(sset.where(kind=("left", "right"))) else None
    protocol = "paper" if sset.fixed_roles else "causal"  # .mat data: roles fixed by the file
    try:
        ts = TaskSet(lc if protocol == "paper" and lc is not None else sset,
                     TaskConfig(protocol=protocol))  # fmt: skip
        if ts.eval_pairs:
            b = ts.batch(ts.eval_pairs[:8])
            for t in (b.xc, b.yc, b.xt):
                if not torch.isfinite(t).all():
                    return "bad", "a non-finite value reached a tensor"
    except (SchemaError, ValueError) as e:
        if not _raised_by_project(e):
            return "bad", f"task builder: {type(e).__name__}: {e}"
        return "read", f"read; tasks refused: {e}"
    except Exception as e:  # noqa: BLE001
        return "bad", f"task builder: {type(e).__name__}: {e}"
    return "read", f"{len(sset)} scenarios"


def campaign(trials: int, seed: int, folder: Path, progress: bool = True) -> dict:
    """``trials`` random cases (format, one to three operations); the tally and the bad ones."""
    from tqdm.auto import tqdm

    rng = random.Random(seed)
    tally: Counter = Counter()
    bad = []
    for i in tqdm(range(trials), disable=not progress, desc="corrupted inputs"):
        fmt = rng.choice(FORMATS)
        ops = rng.sample(OPS, rng.choice([1, 1, 2, 3]))
        target = make_case(fmt, ops, rng.randrange(2**31), folder / f"case{i}")
        outcome, detail = judge(target)
        tally[(fmt, outcome)] += 1
        if outcome == "bad":
            bad.append({"format": fmt, "ops": ops, "detail": detail[:300]})
    return {"trials": trials, "tally": {f"{f}/{o}": n for (f, o), n in sorted(tally.items())},
            "bad": bad}  # fmt: skip


def main(argv=None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(description="corrupted-input campaign over every reader")
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        out = campaign(a.trials, a.seed, Path(d))
    print(json.dumps(out, indent=1))
    return 0 if not out["bad"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
