"""Paired comparisons of two models on the same forecasts, with intervals.

``paired_bootstrap``: the difference of lateral RMSE (model a minus model b) at one horizon, and
its 95 % percentile interval from resampling whole test scenarios with replacement (forecasts of
one scenario share its traffic, so they are resampled together); both models are scored on the
same resampled forecasts, which is what makes the comparison paired.

``coverage_bootstrap``: one model's lateral central-interval coverage at one horizon, with the
95 % interval over the same scenario resamples (a test set of 30 scenarios pins a coverage of
0.8 down to about +-0.06, which a single number hides).
"""

from __future__ import annotations

import numpy as np
import torch

from .metrics import horizon_index, pit_values

__all__ = ["paired_bootstrap", "coverage_bootstrap"]


def _squared_lateral_errors(f, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(squared lateral error of the predictive mean at target frame j, valid) per forecast."""
    mean = f.loc[:, :, j, 0].mean(0)  # [B] the mixture's mean, lateral
    err = (mean - f.y[:, j, 0]) ** 2
    return err.double().numpy(), f.mask[:, j].numpy()


def _scenario_resamples(scen: np.ndarray, n_boot: int, seed: int):
    """(per-forecast scenario index, multinomial weights [n_boot, n_scenarios]) of resampling
    whole scenarios with replacement."""
    ids, inv = np.unique(scen, return_inverse=True)
    rng = np.random.default_rng(seed)
    w = rng.multinomial(len(ids), np.full(len(ids), 1.0 / len(ids)), size=n_boot)
    return inv, w


def coverage_bootstrap(
    f, horizon_s: float, level: float = 0.9, n_boot: int = 2000, seed: int = 0
) -> dict | None:
    """Coverage of the lateral central ``level`` interval of the predictive mixture at
    ``horizon_s`` (the ``coverage_90`` of :func:`~arnp_pyro.inference.metrics.horizon_metrics`
    for level 0.9), with its 95 % interval over scenario resamples. None when no forecast
    reaches the horizon."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"coverage_bootstrap: level must be in (0, 1), got {level!r}")
    j = horizon_index(f.lead, horizon_s)
    if j is None:
        return None
    m = f.mask[:, j]  # [B]
    if not m.any():
        return None
    valid = m.numpy()
    pit = pit_values(f.loc[:, m, j, 0], f.scale[:, m, j, 0], f.y[m, j, 0])  # [n]
    inside = ((pit - 0.5).abs() <= level / 2).double().numpy()
    inv, w = _scenario_resamples(np.asarray(f.scenario)[valid], n_boot, seed)
    hits = np.bincount(inv, weights=inside, minlength=w.shape[1])
    n = np.bincount(inv, minlength=w.shape[1]).astype(float)
    lo, hi = np.percentile((w @ hits) / (w @ n), [2.5, 97.5])
    return {
        "coverage": float(inside.mean()),
        "ci95": [float(lo), float(hi)],
        "n_scenarios": int(w.shape[1]),
        "n_forecasts": int(n.sum()),
    }


def paired_bootstrap(fa, fb, horizon_s: float, n_boot: int = 2000, seed: int = 0) -> dict | None:
    """RMSE_a - RMSE_b of the lateral offset at ``horizon_s`` on the forecasts both hold (the
    same tasks in the same order), with the 95 % interval over scenario resamples.

    Returns None when no forecast reaches the horizon."""
    if fa.scenario != fb.scenario or fa.y.shape != fb.y.shape or not torch.equal(fa.y, fb.y):
        raise ValueError("paired_bootstrap: the two models' forecasts are not of the same tasks")
    j = horizon_index(fa.lead, horizon_s)
    if j is None:
        return None
    ea, valid = _squared_lateral_errors(fa, j)
    eb, _ = _squared_lateral_errors(fb, j)
    scen = np.asarray(fa.scenario)[valid]
    if len(scen) == 0:
        return None
    inv, w = _scenario_resamples(scen, n_boot, seed)  # w [n_boot, S]
    n_scen = w.shape[1]
    # per scenario: sums of squared errors and counts, so a resample is a weighted sum
    sa = np.bincount(inv, weights=ea[valid], minlength=n_scen)
    sb = np.bincount(inv, weights=eb[valid], minlength=n_scen)
    n = np.bincount(inv, minlength=n_scen).astype(float)
    cnt = w @ n
    diff = np.sqrt((w @ sa) / cnt) - np.sqrt((w @ sb) / cnt)
    lo, hi = np.percentile(diff, [2.5, 97.5])
    return {
        "difference": float(np.sqrt(sa.sum() / n.sum()) - np.sqrt(sb.sum() / n.sum())),
        "ci95": [float(lo), float(hi)],
        "n_scenarios": int(n_scen),
        "n_forecasts": int(n.sum()),
    }
