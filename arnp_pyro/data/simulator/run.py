"""run"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict

import numpy as np
import pandas as pd

from arnp_pyro.data.scenario_set import ScenarioFolder, ScenarioSet, ScenarioWriter

from .batch import simulate_worlds
from .config import SimConfig
from .tracks import track_columns, world_scenario_row


def _simulate_part(cfg: SimConfig, indices: range, progress: bool = False, chunk: int = 256):
    """The scenarios ``indices``: their tracks' columns (a list of arrays each, one array a
    chunk, in scenario order), their scenario rows and the rejected attempts. A worker's share
    of :func:`simulate`.

    Simulated ``chunk`` scenarios at a time, each chunk's worlds and per-world columns dropped
    once its rows are joined: the memory is about that of the rows."""
    from tqdm.auto import tqdm

    cols: dict[str, list] = {}
    rows, rejected = [], 0
    with tqdm(total=len(indices), disable=not progress, desc="simulating", unit="scen") as bar:
        for lo in range(0, len(indices), chunk):
            part = indices[lo : lo + chunk]
            worlds, r = simulate_worlds(cfg, window_only=True, indices=part)
            rejected += r
            per = [track_columns(w, cfg, i, sid)
                   for i, (sid, w) in zip(part, worlds, strict=True)]  # fmt: skip
            rows += [world_scenario_row(sid, w, cfg) for sid, w in worlds]
            del worlds
            for c in per[0]:
                cols.setdefault(c, []).append(np.concatenate([d[c] for d in per]))
            bar.update(len(part))
    return cols, rows, rejected


def simulate(
    cfg: SimConfig | None = None, progress: bool = False, workers: int = 1, **kwargs
) -> ScenarioSet:
    """Simulate ``cfg.n_scenarios`` scenarios; keywords override fields of ``cfg``.

    ``workers`` processes simulate contiguous shares of the scenarios; scenario ``i`` depends
    on ``(seed, i)`` alone, so the set is the same whatever the count."""
    cfg = SimConfig(**{**(asdict(cfg) if cfg else {}), **kwargs})
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    n = cfg.n_scenarios
    if workers == 1 or n < 2:
        parts = [_simulate_part(cfg, range(n), progress)]
    else:
        parts = _simulate_parallel(cfg, workers, progress)
    return _as_set(parts, cfg)


def _as_set(parts: list, cfg: SimConfig, split: str = "") -> ScenarioSet:
    """The scenario set of :func:`_simulate_part`'s results (in scenario order)."""
    meta = {
        "generator": "arnp_pyro.data.simulator",
        "config": asdict(cfg),
        "rejected_attempts": sum(p[2] for p in parts),
    }
    tracks = pd.DataFrame({c: _joined([a for p in parts for a in p[0].pop(c)])
                           for c in list(parts[0][0])})  # fmt: skip
    rows = pd.DataFrame([r for p in parts for r in p[1]])
    if split:
        rows["split"] = split
    return ScenarioSet(tracks, rows, meta)  # the table built once for all worlds


def simulate_to(
    path,
    cfg: SimConfig | None = None,
    progress: bool = False,
    workers: int = 1,
    part: int = 512,
    split: str = "",
    **kwargs,
) -> ScenarioFolder:
    """Simulate into the scenario-set folder ``path``, ``part`` scenarios at a time, each part's
    tracks appended to the file as they are made: about one part's memory per process, whatever
    ``n_scenarios``. The same set as ``simulate(...)`` saved (every scenario named ``split``
    where given); written under a temporary name and renamed into place when whole."""
    cfg = SimConfig(**{**(asdict(cfg) if cfg else {}), **kwargs})
    if workers < 1 or part < 1:
        raise ValueError(f"workers and part must be >= 1, got {workers}, {part}")
    from tqdm.auto import tqdm

    n = cfg.n_scenarios
    shares = [range(lo, min(lo + part, n)) for lo in range(0, n, part)]
    rejected = 0
    bar = tqdm(total=n, disable=not progress, desc="simulating", unit="scen")
    with ScenarioWriter(path) as w:
        for r, res in zip(shares, _parts_in_order(cfg, shares, workers), strict=True):
            rejected += res[2]
            one = _as_set([res], cfg, split)
            w.write(one)
            bar.update(len(r))
        w.meta = {**one.meta, "rejected_attempts": rejected}
    bar.close()
    return ScenarioFolder(path)


def _parts_in_order(cfg: SimConfig, shares: list, workers: int):
    """:func:`_simulate_part` of each share, in order: here, or in ``workers`` spawned
    processes (at most two shares a worker waiting to be written)."""
    if workers == 1:
        for r in shares:
            yield _simulate_part(cfg, r)
        return
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as ex:
        futs = deque()
        for r in shares:
            futs.append(ex.submit(_simulate_part, cfg, r))
            if len(futs) >= 2 * workers:
                yield futs.popleft().result()
        while futs:
            yield futs.popleft().result()


def _joined(arrays: list) -> np.ndarray:
    """The arrays end to end (the one array itself, without a copy)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def _simulate_parallel(cfg: SimConfig, workers: int, progress: bool) -> list:
    """:func:`_simulate_part` of about four contiguous shares a worker, in ``workers`` spawned
    processes (:func:`_parts_in_order`), in scenario order."""
    from tqdm.auto import tqdm

    n = cfg.n_scenarios
    edges = np.linspace(0, n, min(n, 4 * workers) + 1).round().astype(int)
    shares = [range(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    parts = []
    with tqdm(total=n, disable=not progress, desc=f"simulating ({workers} workers)",
              unit="scen") as bar:  # fmt: skip
        for r, part in zip(shares, _parts_in_order(cfg, shares, workers), strict=True):
            parts.append(part)
            bar.update(len(r))
    return parts
