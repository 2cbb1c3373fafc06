"""Recalibration fitted on validation forecasts, applied to test forecasts.

* Variance scaling: per target frame and axis, the spread of the mixture around its mean is
  multiplied by the factor c that minimises the validation NLL of that axis (grid search over
  c in [0.1, 10], log-spaced): ``loc' = mean + c (loc - mean)``, ``scale' = c scale``.
* Coverage scaling: per target frame and axis, the smallest factor c (the same spread scaling)
  under which the central ``level`` interval covers at least ``level`` of the validation
  outcomes, a split-conformal rule on the spread. Fitted on one slice of the validation
  forecasts (e.g. the manoeuvre's, where a model is least calibrated) and applied to all.
* Isotonic recalibration (Kuleshov, Fenner & Ermon 2018): per horizon and axis, the map
  R(p) = P_val(PIT <= p), the isotonic regression of the empirical on the predicted CDF
  (``scipy.optimize.isotonic_regression``); test PIT values become R(PIT). It changes quantiles
  (coverage, calibration error), not the densities, so no NLL is reported after it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import isotonic_regression

__all__ = [
    "fit_variance_scaling",
    "fit_coverage_scaling",
    "apply_variance_scaling",
    "IsotonicCalibrator",
    "pav",
]


def _axis_nll(loc, scale, y, mask):
    """Per-frame mean NLL of each axis' mixture marginal: [S, B, Nt, d] -> [Nt, d]."""
    lp = torch.distributions.Normal(loc, scale, validate_args=False).log_prob(y)  # [S,B,Nt,d]
    lp = torch.logsumexp(lp, 0) - math.log(loc.shape[0])  # [B, Nt, d]
    m = mask[..., None].to(lp.dtype)
    return -(lp * m).sum(0) / m.sum(0).clamp_min(1)


def fit_variance_scaling(loc, scale, y, mask, grid=None) -> torch.Tensor:
    """Factors [Nt, d] minimising the validation NLL per target frame and axis."""
    grid = torch.logspace(-1, 1, 61) if grid is None else torch.as_tensor(grid)
    best_nll = None
    best = torch.ones(loc.shape[-2:])
    for c in grid:
        lo, sc = apply_variance_scaling(loc, scale, torch.full(loc.shape[-2:], float(c)))
        nll = _axis_nll(lo, sc, y, mask)
        if best_nll is None:
            best_nll = nll
            best = torch.full_like(nll, float(c))
        else:
            better = nll < best_nll
            best_nll = torch.where(better, nll, best_nll)
            best = torch.where(better, torch.full_like(nll, float(c)), best)
    return best


def fit_coverage_scaling(loc, scale, y, mask, level: float = 0.9, grid=None) -> torch.Tensor:
    """Factors [Nt, d]: per target frame and axis, the smallest factor of ``grid`` (default
    0.25-4, log-spaced, 121 values) whose scaled mixture's central ``level`` interval covers at
    least ``level`` of the outcomes ``y`` where ``mask`` is set; the largest where none does.
    Coverage grows with the factor, so that is where the interval first covers enough."""
    from .metrics import pit_values

    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    grid = torch.logspace(math.log10(0.25), math.log10(4.0), 121) if grid is None else grid
    grid = torch.sort(torch.as_tensor(grid, dtype=loc.dtype, device=loc.device)).values
    m = mask[..., None].to(loc.dtype)  # [B, Nt, 1]
    best = torch.full(loc.shape[-2:], float(grid[-1]), dtype=loc.dtype, device=loc.device)
    found = torch.zeros(loc.shape[-2:], dtype=torch.bool, device=loc.device)  # [Nt, d]
    for c in grid:
        lo, sc = apply_variance_scaling(loc, scale, torch.full_like(best, float(c)))
        inside = ((pit_values(lo, sc, y) - 0.5).abs() <= level / 2).to(loc.dtype)  # [B, Nt, d]
        cov = (inside * m).sum(0) / m.sum(0).clamp_min(1)  # [Nt, d]
        new = (cov >= level) & ~found
        best = torch.where(new, c, best)
        found |= new
    return best


def apply_variance_scaling(loc, scale, factors):
    """Scale the mixture's spread around its mean by factors [Nt, d]."""
    mean = loc.mean(0, keepdim=True)
    f = factors.to(loc.dtype)
    return mean + f * (loc - mean), scale * f


def pav(y: np.ndarray) -> np.ndarray:
    """The non-decreasing least-squares fit to the sequence y (pool-adjacent-violators, by
    ``scipy.optimize.isotonic_regression``)."""
    y = np.asarray(y, dtype=float)
    if y.size == 0:
        return y
    return isotonic_regression(y, increasing=True).x


class IsotonicCalibrator:
    """Isotonic map from predicted to observed CDF values, one per (horizon, axis) key."""

    def __init__(self):
        self.maps: dict = {}

    def fit(self, key, pit_val) -> IsotonicCalibrator:
        p = np.sort(np.asarray(pit_val, dtype=float))
        if len(p) == 0:
            return self
        emp = np.arange(1, len(p) + 1) / len(p)
        self.maps[key] = (
            np.concatenate([[0.0], p, [1.0]]),
            np.concatenate([[0.0], pav(emp), [1.0]]),
        )
        return self

    def transform(self, key, pit) -> np.ndarray:
        if key not in self.maps:
            return np.asarray(pit)
        x, yv = self.maps[key]
        return np.interp(np.asarray(pit, dtype=float), x, yv)
