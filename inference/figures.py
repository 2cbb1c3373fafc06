"""Figure data from forecasts and metrics, drawn by :mod:`arnp_pyro.plotting`: fan charts of the
lateral offset against time for every model on the same forecasts, and error against horizon per
manoeuvre phase.

The fan charts' bands are central intervals of each forecast's predictive mixture (the S
Gaussian components a :class:`~arnp_pyro.inference.predict.Prediction` holds), estimated from
``n`` draws of that mixture, not from the S samples alone, and drawn around its median.
"""

from __future__ import annotations

import numpy as np
import torch

from .evaluate import GROUPS, Forecasts
from .predict import mixture_draws

__all__ = [
    "FAN_LEVELS",
    "fan_indices",
    "fan_series",
    "plot_fan_charts_of",
    "phase_curves",
    "plot_error_by_phase_of",
]

#: central-interval levels of the fan charts' bands, widest first
FAN_LEVELS = (0.9, 0.5)


def fan_indices(f: Forecasts, t0: float = -2.0) -> dict:
    """``label -> position`` of one forecast per true outcome (left, right, keep, in that order):
    the one made nearest ``t0`` with every target observed, from the first scenario of that
    outcome in the evaluation order."""
    full = f.mask.all(1)  # [B]
    out = {}
    for kind in ("left", "right", "keep"):
        idx = [i for i, k in enumerate(f.kind or []) if k == kind and bool(full[i])]
        if not idx:
            continue
        first = f.scenario[idx[0]]
        idx = [i for i in idx if f.scenario[i] == first]
        i = min(idx, key=lambda i: abs(float(f.t0[i]) - t0))
        out[f"{kind}, {first}, t0 = {float(f.t0[i]):+.1f} s"] = i
    return out


def fan_series(f: Forecasts, batch, i: int, n: int = 1000, seed: int = 0) -> dict:
    """Lateral offset against time of forecast ``i`` of ``f`` (``batch``: its task, batch size 1):
    observed history, truth, predictive median and the :data:`FAN_LEVELS` bands."""
    hist = batch.yc[0][batch.mask_c[0]][:, 0]  # [nc] lateral, m from the position at t0
    Nc = batch.yc.shape[1]
    dt = float(batch.lead[0, 0])
    t_hist = (torch.arange(Nc, dtype=torch.float) - (Nc - 1)) * dt  # [Nc] s, t0 last
    keep = f.mask[i]  # [Nt]
    draws = mixture_draws(f.loc[:, i : i + 1], f.scale[:, i : i + 1], n, seed)  # [n, 1, Nt, d]
    draws = draws[:, 0, :, 0]  # [n, Nt] lateral
    draws = draws[:, keep]
    bands = {}
    for level in FAN_LEVELS:
        q = torch.quantile(draws, torch.tensor([(1 - level) / 2, (1 + level) / 2]), dim=0)
        bands[level] = (q[0].numpy(), q[1].numpy())
    return {
        "t_hist": t_hist[batch.mask_c[0]].numpy(),
        "hist": hist.numpy(),
        "t": f.lead[i][keep].numpy(),
        "truth": f.y[i][keep][:, 0].numpy(),
        "median": draws.median(0).values.numpy(),
        "bands": bands,
    }


def plot_fan_charts_of(forecasts: dict, tasks, path, title: str | None = None, seed: int = 0):
    """:func:`arnp_pyro.plotting.plot_fan_charts` of ``model -> Forecasts`` (all made on
    ``tasks.eval_pairs``, in that order): a row per outcome of :func:`fan_indices` (chosen on the
    first model's forecasts, the same forecasts for every model), a column per model. Returns
    False when there is nothing to draw."""
    from arnp_pyro.plotting import plot_fan_charts

    if not forecasts:
        return False
    rows = fan_indices(next(iter(forecasts.values())))
    if not rows:
        return False
    grid = {}
    for label, i in rows.items():
        b = tasks.batch([tasks.eval_pairs[i]])
        grid[label] = {m: fan_series(f, b, i, seed=seed) for m, f in forecasts.items()}
    plot_fan_charts(grid, path, levels=FAN_LEVELS, title=title)
    return True


def phase_curves(results: dict, key: str) -> dict:
    """``group -> model -> {horizon: value}`` of metric ``key`` from :func:`evaluate` results
    (``model -> metrics``): "all" and each non-empty phase of :data:`GROUPS` without a side."""
    out = {}
    for m, r in results.items():
        groups = {"all": r["per_horizon"]}
        groups.update({g: v["per_horizon"] for g, v in r.get("per_phase", {}).items()})
        for g, per_h in groups.items():
            if "_" in g or (g != "all" and g not in GROUPS):  # no side split, known phases
                continue
            vals = {float(h): v.get(key) for h, v in per_h.items()}
            vals = {h: v for h, v in vals.items() if v is not None and np.isfinite(v)}
            if vals:
                out.setdefault(g, {})[m] = vals
    return out


def plot_error_by_phase_of(results: dict, path, title: str | None = None) -> bool:
    """:func:`arnp_pyro.plotting.plot_error_by_phase`: lateral RMSE and lateral NLL against
    horizon, a column per phase, every model on each panel."""
    from arnp_pyro.plotting import plot_error_by_phase

    rows = {
        "lateral RMSE (m)": phase_curves(results, "lateral_rmse"),
        "lateral NLL (nats)": phase_curves(results, "nll_lateral"),
    }
    rows = {k: v for k, v in rows.items() if v}
    if not rows:
        return False
    plot_error_by_phase(rows, path, title=title)
    return True
