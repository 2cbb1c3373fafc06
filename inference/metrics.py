"""Metrics of probabilistic trajectory forecasts (metres, seconds, nats).

All functions take the equal-weight Gaussian mixture of a :class:`~.predict.Prediction`
(components ``loc``, ``scale`` [S, B, Nt, d]) and/or its samples, the truth ``y`` [B, Nt, d],
the mask [B, Nt] and the lead times [B, Nt]. Errors are *prediction minus truth*; axis 0 is
lateral (positive to the right), axis 1 longitudinal.
"""

from __future__ import annotations

import math

import torch
from pyro.ops.stats import crps_empirical, energy_score_empirical

__all__ = [
    "mixture_cdf",
    "mixture_quantile",
    "pit_values",
    "horizon_index",
    "horizon_metrics",
    "trajectory_metrics",
    "quantile_calibration_error",
    "COVERAGE_LEVELS",
]

COVERAGE_LEVELS = (0.5, 0.8, 0.9, 0.95)
AXES = ("lateral", "longitudinal")


def mixture_cdf(loc, scale, y):
    """CDF of the equal-weight mixture at y, per axis: loc/scale [S, ...], y [...] -> [...]
    (the standard normal CDF, ``ndtr``, of each component's z-score, without building a
    distribution object: the bisection of :func:`mixture_quantile` calls it 30 times)."""
    return torch.special.ndtr((y - loc) / scale).mean(0)


def mixture_quantile(loc, scale, q: float, iters: int = 30):
    """The q-quantile of the mixture per element, by bisection: [S, ...] -> [...].

    It lies between the least and the greatest of the components' own q-quantiles (there the
    mixture's CDF is at most and at least q), so the bisection starts from them: after 30
    halvings the bracket is under 1e-9 of its width, below float32's resolution."""
    zq = float(torch.distributions.Normal(0.0, 1.0).icdf(torch.tensor(q)))
    comp = loc + zq * scale  # [S, ...] each component's q-quantile
    lo, hi = comp.min(0).values, comp.max(0).values
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        below = mixture_cdf(loc, scale, mid) < q
        lo = torch.where(below, mid, lo)
        hi = torch.where(below, hi, mid)
    return 0.5 * (lo + hi)


def pit_values(loc, scale, y):
    """Exact probability integral transform of y under the mixture, [B, Nt, d]."""
    return mixture_cdf(loc, scale, y)


def horizon_index(lead: torch.Tensor, horizon_s: float) -> int | None:
    """Index of the target frame at ``horizon_s`` ahead (leads are the same for every task)."""
    row = lead[0]
    j = int(torch.argmin((row - horizon_s).abs()))
    return j if abs(float(row[j]) - horizon_s) < 1e-3 else None


def _mix_lp(loc, scale, y):
    lp = torch.distributions.Normal(loc, scale, validate_args=False).log_prob(y)  # [S, ..., d]
    return lp


def quantile_calibration_error(pit: torch.Tensor, levels=None) -> float:
    """Kuleshov et al. (2018): mean |empirical frequency(PIT <= p) - p| over levels p."""
    if pit.numel() == 0:
        return float("nan")
    levels = torch.linspace(0.05, 0.95, 19) if levels is None else torch.as_tensor(levels)
    freq = (pit[None, :] <= levels[:, None]).float().mean(1)
    return float((freq - levels).abs().mean())


def horizon_metrics(loc, scale, samples, y, mask, lead, horizons=(1.0, 2.0, 3.0, 4.0, 5.0)):
    """Per-horizon metrics: dict horizon (s) -> dict of numbers (and ``n``, the sample count)."""
    out = {}
    mean = loc.mean(0)  # [B, Nt, d]
    for h in horizons:
        j = horizon_index(lead, h)
        if j is None:
            continue
        m = mask[:, j]
        n = int(m.sum())
        if n == 0:
            continue
        yj = y[m, j]  # [n, d]
        mj = mean[m, j]
        lj, sj = loc[:, m, j], scale[:, m, j]  # [S, n, d]
        err = mj - yj
        lp_axis = torch.logsumexp(_mix_lp(lj, sj, yj), 0) - math.log(lj.shape[0])  # [n, d]
        lp_joint = torch.logsumexp(_mix_lp(lj, sj, yj).sum(-1), 0) - math.log(lj.shape[0])
        pit = pit_values(lj, sj, yj)  # [n, d]
        smp = samples[:, m, j]  # [S, n, d]
        r = {"n": n}
        for a, name in enumerate(AXES):
            e = err[:, a]
            r[f"{name}_mean_error"] = float(e.mean())
            r[f"{name}_error_std"] = float(e.std()) if n > 1 else 0.0
            r[f"{name}_mae"] = float(e.abs().mean())
            r[f"{name}_rmse"] = float(e.pow(2).mean().sqrt())
            r[f"nll_{name}"] = float(-lp_axis[:, a].mean())
            r[f"crps_{name}"] = float(crps_empirical(smp[..., a], yj[:, a]).mean())
            for c in COVERAGE_LEVELS:
                inside = (pit[:, a] - 0.5).abs() <= c / 2
                r[f"coverage_{int(c * 100)}_{name}"] = float(inside.float().mean())
            lo = mixture_quantile(lj[..., a], sj[..., a], 0.05)
            hi = mixture_quantile(lj[..., a], sj[..., a], 0.95)
            r[f"sharpness_90_{name}"] = float((hi - lo).mean())
            r[f"qce_{name}"] = quantile_calibration_error(pit[:, a])
            r[f"pred_std_{name}"] = float(
                ((sj[..., a] ** 2 + lj[..., a] ** 2).mean(0) - mj[:, a] ** 2)
                .clamp_min(0)
                .sqrt()
                .mean()
            )
        de = err.norm(dim=-1)
        r["euclidean_mae"] = float(de.mean())
        r["euclidean_rmse"] = float(de.pow(2).mean().sqrt())
        r["nll"] = float(-lp_joint.mean())
        r["energy_score"] = float(_energy(smp, yj))
        # short names of the stable metrics.json schema (lateral axis)
        r["coverage_50"] = r["coverage_50_lateral"]
        r["coverage_90"] = r["coverage_90_lateral"]
        out[h] = r
    return out


def _energy(samples, y):
    """Mean energy score of samples [S, n, d] against y [n, d] (pyro.ops.stats)."""
    return energy_score_empirical(samples.transpose(0, 1), y).mean()  # pred [n, S, d]


def trajectory_metrics(loc, scale, samples, y, mask):
    """Whole-trajectory metrics: ADE, FDE, mean NLL per point, energy score per trajectory."""
    mean = loc.mean(0)
    de = (mean - y).norm(dim=-1)  # [B, Nt]
    m = mask.float()
    ade = float((de * m).sum() / m.sum().clamp_min(1))
    idx = mask.sum(1) - 1  # last valid target frame (targets are contiguous from t0)
    valid = idx >= 0
    fde = float(de[valid, idx[valid]].mean()) if valid.any() else float("nan")
    lp = torch.logsumexp(_mix_lp(loc, scale, y).sum(-1), 0) - math.log(loc.shape[0])  # [B, Nt]
    nll = float(-(lp * m).sum() / m.sum().clamp_min(1))
    full = mask.all(1)
    es = float("nan")
    if full.any():
        sm = samples[:, full].flatten(2)  # [S, b, Nt*d]
        yt = y[full].flatten(1)  # [b, Nt*d]
        es = float(energy_score_empirical(sm.transpose(0, 1), yt).mean())
    return {
        "ade": ade,
        "fde": fde,
        "nll_per_point": nll,
        "energy_score_trajectory": es,
        "n_tasks": int(mask.shape[0]),
        "n_points": int(mask.sum()),
    }
