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
    "mixture_icdf",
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
    distribution object)."""
    return torch.special.ndtr((y - loc) / scale).mean(0)


def mixture_icdf(loc, scale, u, max_iter: int = 100, chunk: int = 1 << 22):
    """The inverse CDF of the equal-weight mixture at the levels ``u`` per element:
    loc/scale [S, ...], u [..., K] -> [..., K] (``u`` clamped to [eps, 1 - eps] of its dtype).

    The u-quantile lies between the least and the greatest of the components' own u-quantiles
    (there the mixture's CDF is at most and at least u). From that bracket, safeguarded Newton
    steps on F(x) - u with the mixture's density (Numerical Recipes' ``rtsafe``): a step that
    leaves the bracket, or that does not at least halve the one before, is a bisection instead,
    so it converges at least as fast as bisection and quadratically near the root. An element
    stops where F(x) = u to rounding, or where its step or its bracket is below a few ulps of
    ``x``. The elements are independent: they are solved in slices of the first batch axis of
    about ``chunk`` [S, ..., K] values each, which stay in cache."""
    if loc.dim() < 2:
        return _icdf(loc, scale, u, max_iter)
    per_row = loc.shape[0] * math.prod(loc.shape[2:]) * u.shape[-1]  # [S, 1, ..., K] values
    rows = max(1, chunk // max(1, per_row))  # rows of the first batch axis in a slice
    if loc.shape[1] <= rows:
        return _icdf(loc, scale, u, max_iter)
    return torch.cat([_icdf(loc[:, i : i + rows], scale[:, i : i + rows], u[i : i + rows],
                            max_iter) for i in range(0, loc.shape[1], rows)])  # fmt: skip


def _icdf(loc, scale, u, max_iter: int):
    """:func:`mixture_icdf` of one slice."""
    eps = torch.finfo(u.dtype).eps
    u = u.clamp(eps, 1 - eps)
    loc, scale = loc[..., None], scale[..., None]  # [S, ..., 1]
    comp = loc + torch.special.ndtri(u)[None] * scale  # [S, ..., K] each component's quantile
    lo, hi = comp.amin(0), comp.amax(0)  # [..., K]
    x = 0.5 * (lo + hi)
    dx_old = hi - lo
    tol = 4 * eps * (x.abs() + scale.amin(0))
    done = torch.zeros_like(x, dtype=torch.bool)  # converged elements stay where they are
    for _ in range(max_iter):
        z = (x[None] - loc) / scale  # [S, ..., K]
        g = torch.special.ndtr(z).mean(0) - u  # F(x) - u
        dens = (torch.exp(-0.5 * z * z) / scale).mean(0) / math.sqrt(2 * math.pi)
        done = done | (g.abs() <= 2 * eps)  # F(x) = u to its rounding
        below = g < 0
        lo, hi = torch.where(below, x, lo), torch.where(below, hi, x)
        newton = x - g / dens
        ok = (newton >= lo) & (newton <= hi) & (2 * g.abs() <= dx_old * dens)
        x_new = torch.where(done, x, torch.where(ok, newton, 0.5 * (lo + hi)))
        dx_old, x = (x_new - x).abs(), x_new
        done = done | (dx_old <= tol) | (hi - lo <= tol)
        if bool(done.all()):
            break
    return x


def mixture_quantile(loc, scale, q: float):
    """The q-quantile of the mixture per element (:func:`mixture_icdf`): [S, ...] -> [...]."""
    u = torch.full((*loc.shape[1:], 1), q, dtype=loc.dtype, device=loc.device)
    return mixture_icdf(loc, scale, u)[..., 0]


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
