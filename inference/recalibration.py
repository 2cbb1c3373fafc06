"""Recalibration fitted on validation forecasts, applied to test forecasts.

* Variance scaling: per target frame and axis, the spread of the mixture around its mean is
  multiplied by the factor c that minimises the validation NLL of that axis (grid search over
  c in [0.1, 10], log-spaced): ``loc' = mean + c (loc - mean)``, ``scale' = c scale``.
* Coverage scaling, split-conformal: per target frame and axis, the spread factor c (the same
  scaling) whose central ``level`` interval covers a new exchangeable outcome with probability
  at least ``level``: the ``ceil((n + 1) level)``-th smallest of the n validation outcomes'
  scores, each the smallest c whose interval holds it (:func:`fit_coverage_scaling`). Fitted on
  all validation forecasts, or on one slice of them (the manoeuvre's, where a model is least
  calibrated) and applied to all. Forecasts of one scenario at several t0 are not independent,
  so the guarantee holds across scenarios, not point by point.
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
    "conformal_scores",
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


def conformal_scores(loc, scale, y, level: float = 0.9) -> torch.Tensor:
    """Each outcome's score [B, Nt, d]: the smallest factor ``c`` for which the central
    ``level`` interval of the mixture scaled by ``c`` around its mean holds it."""
    from .metrics import mixture_quantile

    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    mean = loc.mean(0)  # [B, Nt, d]
    q_lo = mixture_quantile(loc, scale, (1 - level) / 2)
    q_hi = mixture_quantile(loc, scale, (1 + level) / 2)
    tiny = torch.finfo(loc.dtype).tiny
    above = (y - mean) / (q_hi - mean).clamp_min(tiny)
    below = (mean - y) / (mean - q_lo).clamp_min(tiny)
    return torch.where(y >= mean, above, below)


def fit_coverage_scaling(loc, scale, y, mask, level: float = 0.9) -> torch.Tensor:
    """Split-conformal spread factors [Nt, d]: per target frame and axis, the factor that
    scales the mixture's spread around its mean (:func:`apply_variance_scaling`) so that its
    central ``level`` interval covers a new outcome with probability at least ``level``, for
    outcomes exchangeable with the calibration ones ``y`` (where ``mask`` is set).

    Scaling around the mean is an affine map of the predictive, so its central interval is
    ``mean + c (Q - mean)`` for the mixture's own quantiles ``Q``. The score of an outcome is
    the smallest ``c`` whose interval holds it: ``(y - mean) / (Q_hi - mean)`` above the mean,
    ``(mean - y) / (mean - Q_lo)`` below. The factor is the ``ceil((n + 1) level)``-th smallest
    of the ``n`` scores (the finite-sample conformal quantile); ``inf`` when that exceeds ``n``
    (too few outcomes for the level). For continuous scores the coverage is then at least
    ``level`` and below ``level + 1 / (n + 1)``."""
    score = conformal_scores(loc, scale, y, level)  # [B, Nt, d]
    score = torch.where(mask[..., None], score, torch.full_like(score, math.inf))
    n = mask.sum(0)  # [Nt] outcomes per target frame
    k = torch.ceil((n + 1).to(loc.dtype) * level).long()  # [Nt] the rank, 1-based
    ordered = torch.sort(score, dim=0).values  # [B, Nt, d], masked ones (inf) last
    idx = (k - 1).clamp(0, max(score.shape[0] - 1, 0))[None, :, None].expand(1, *score.shape[1:])
    out = torch.gather(ordered, 0, idx)[0]  # [Nt, d]
    return torch.where((k > n)[:, None], torch.full_like(out, math.inf), out)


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
