"""Paired comparisons of two models on the same forecasts, with intervals.

``paired_bootstrap``: the difference of lateral RMSE (model a minus model b) at one horizon, and
its 95 % percentile interval from resampling whole test scenarios with replacement (forecasts of
one scenario share its traffic, so they are resampled together); both models are scored on the
same resampled forecasts, which is what makes the comparison paired.
"""

from __future__ import annotations

import numpy as np
import torch

from .metrics import horizon_index

__all__ = ["paired_bootstrap"]


def _squared_lateral_errors(f, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(squared lateral error of the predictive mean at target frame j, valid) per forecast."""
    mean = f.loc[:, :, j, 0].mean(0)  # [B] the mixture's mean, lateral
    err = (mean - f.y[:, j, 0]) ** 2
    return err.double().numpy(), f.mask[:, j].numpy()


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
    ids, inv = np.unique(scen, return_inverse=True)
    # per scenario: sums of squared errors and counts, so a resample is a weighted sum
    sa = np.bincount(inv, weights=ea[valid], minlength=len(ids))
    sb = np.bincount(inv, weights=eb[valid], minlength=len(ids))
    n = np.bincount(inv, minlength=len(ids)).astype(float)
    rng = np.random.default_rng(seed)
    w = rng.multinomial(len(ids), np.full(len(ids), 1.0 / len(ids)), size=n_boot)  # [n_boot, S]
    cnt = w @ n
    diff = np.sqrt((w @ sa) / cnt) - np.sqrt((w @ sb) / cnt)
    lo, hi = np.percentile(diff, [2.5, 97.5])
    return {
        "difference": float(np.sqrt(sa.sum() / n.sum()) - np.sqrt(sb.sum() / n.sum())),
        "ci95": [float(lo), float(hi)],
        "n_scenarios": int(len(ids)),
        "n_forecasts": int(n.sum()),
    }
