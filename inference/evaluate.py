"""Evaluation of any registered model on the forecasts of a task set, with recalibration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from .diagnostics import interval_summary, to_datatree
from .forecasts import Forecasts, spread_scaled
from .metrics import (
    AXES,
    COVERAGE_LEVELS,
    horizon_index,
    horizon_metrics,
    pit_values,
    quantile_calibration_error,
    trajectory_metrics,
)
from .predict import predict
from .recalibration import (
    IsotonicCalibrator,
    apply_variance_scaling,
    fit_coverage_scaling,
    fit_variance_scaling,
)

__all__ = [
    "Forecasts",
    "collect",
    "point_forecasts",
    "mixture",
    "spread_scaled",
    "manoeuvre_scaling",
    "evaluate",
    "scores",
    "phase_metrics",
    "HORIZONS",
    "GROUPS",
]

HORIZONS = (1.0, 2.0, 3.0, 4.0, 5.0)
#: forecast groups reported beside "all": the manoeuvre phases of
#: :func:`arnp_pyro.data.tasks.phase_of`, and the crossing phase split by side
GROUPS = ("crossing", "before", "after", "keep", "crossing_left", "crossing_right")

#: nominal central-interval levels of the reliability diagram (``reliability_lateral``)
RELIABILITY_LEVELS = tuple(round(0.05 * k, 2) for k in range(1, 20))


@torch.no_grad()
def collect(
    model,
    tasks,
    num_samples: int = 32,
    seed: int = 0,
    batch_size: int = 256,
    pairs=None,
    context_points: int | None = None,
    latent_at_mean: bool = False,
) -> Forecasts:
    """Predict every evaluation task of ``tasks`` (CPU tensors in metres).

    ``context_points`` keeps only the last k context frames (the few-shot protocol);
    ``latent_at_mean`` predicts with z at its mean (see :func:`predict`).
    """
    pairs = tasks.eval_pairs if pairs is None else pairs
    parts = []
    for i in range(0, len(pairs), batch_size):
        chunk = pairs[i : i + batch_size]
        b = tasks.batch(chunk)
        if context_points is not None:
            keep = torch.zeros_like(b.mask_c)
            if context_points > 0:
                keep[:, -context_points:] = True
            b.mask_c = b.mask_c & keep
        p = predict(model, b, num_samples, seed=seed + i, latent_at_mean=latent_at_mean)
        parts.append(((p.loc.cpu(), p.scale.cpu(), p.samples.cpu()), _targets(tasks, chunk, b)))
    return _forecasts_of_parts(parts)


def point_forecasts(
    tasks, mean: torch.Tensor, batch_size: int = 256, pairs=None, like: Forecasts | None = None
) -> Forecasts:
    """The forecasts of the evaluation tasks of ``tasks`` whose predictive is the point
    ``mean`` [B, Nt, d] (metres; a saved forecast's predictive mean, in the order of
    :func:`collect`): what a comparison of predictive means (:func:`~.compare.paired_bootstrap`)
    needs, without predicting again. Its components are ``mean`` with scale 0, so only
    mean-based scores of it are meaningful. ``like``: forecasts of the same tasks, whose
    targets, masks and labels are taken instead of batching the tasks again."""
    if like is not None:
        if mean.shape != like.y.shape:
            raise ValueError(f"point_forecasts: means {tuple(mean.shape)} for targets "
                             f"{tuple(like.y.shape)}")  # fmt: skip
        m = mean[None]  # [1, B, Nt, d]
        return replace(like, loc=m, scale=torch.zeros_like(m), samples=m)
    pairs = tasks.eval_pairs if pairs is None else pairs
    if mean.shape[0] != len(pairs):
        raise ValueError(f"point_forecasts: {mean.shape[0]} means for {len(pairs)} tasks")
    parts = []
    for i in range(0, len(pairs), batch_size):
        chunk = pairs[i : i + batch_size]
        m = mean[None, i : i + len(chunk)]  # [1, b, Nt, d]
        parts.append(((m, torch.zeros_like(m), m), _targets(tasks, chunk, tasks.batch(chunk))))
    return _forecasts_of_parts(parts)


def _targets(tasks, chunk, b) -> tuple:
    """What a Forecasts holds of the tasks ``chunk`` (batch ``b``) besides the predictive."""
    return (b.yt, b.mask_t, b.lead, b.scenario, b.t0, tasks.phases(chunk), tasks.kinds(chunk))


def _forecasts_of_parts(parts: list) -> Forecasts:
    """One Forecasts of batches' ``((loc, scale, samples), _targets(...))``."""
    pred = lambda k: torch.cat([p[0][k] for p in parts], 1)  # noqa: E731  # [S, B, Nt, d]
    cat = lambda k: torch.cat([p[1][k] for p in parts], 0)  # noqa: E731
    flat = lambda k: [s for p in parts for s in p[1][k]]  # noqa: E731
    return Forecasts(pred(0), pred(1), pred(2), cat(0), cat(1), cat(2), flat(3), cat(4),
                     flat(5), flat(6))  # fmt: skip


def manoeuvre_scaling(f: Forecasts, level: float = 0.9) -> torch.Tensor:
    """Spread factors [Nt, d] under which the crossing-phase forecasts of ``f`` (validation
    forecasts; on simulated data, a zero-shot calibration) are covered at ``level``
    (:func:`~arnp_pyro.inference.recalibration.fit_coverage_scaling`): the manoeuvre is where a
    model is least calibrated, and the factors are applied to every forecast."""
    idx = [i for i, p in enumerate(f.phase or ()) if p == "crossing"]
    if not idx:
        raise ValueError("manoeuvre_scaling: no crossing-phase forecasts to fit on")
    g = f.select(idx)
    factors = fit_coverage_scaling(g.loc, g.scale, g.y, g.mask, level)
    if torch.isinf(factors).any():
        n = int(g.mask.sum(0).min())
        raise ValueError(
            f"manoeuvre_scaling: {n} crossing-phase forecasts at some target frame, too few for "
            f"a {level:.0%} conformal factor (it needs at least {math.ceil(level / (1 - level))})"
        )
    return factors


def mixture(forecasts: list[Forecasts]) -> Forecasts:
    """The equal-weight mixture of several models' forecasts of the same tasks (a seed
    ensemble): their draws side by side along the sample axis, ``[sum S, B, Nt, d]``.

    Every member must forecast the same tasks (same targets, masks, lead times and scenarios)
    with the same number of draws, so that each has the same weight."""
    if not forecasts:
        raise ValueError("mixture needs at least one Forecasts")
    first = forecasts[0]
    for k, f in enumerate(forecasts[1:], 1):
        same = (
            f.scenario == first.scenario
            and f.y.shape == first.y.shape
            and torch.equal(f.mask, first.mask)
            and torch.equal(f.lead, first.lead)
            and torch.equal(f.y, first.y)
        )
        if not same:
            raise ValueError(f"forecasts[{k}] are of other tasks than forecasts[0]")
        if f.samples.shape[0] != first.samples.shape[0]:
            raise ValueError(
                f"forecasts[{k}] has {f.samples.shape[0]} draws, forecasts[0] "
                f"{first.samples.shape[0]}: an equal-weight mixture needs the same number"
            )
    cat = lambda name: torch.cat([getattr(f, name) for f in forecasts], 0)  # noqa: E731
    return Forecasts(
        cat("loc"), cat("scale"), cat("samples"), first.y, first.mask, first.lead,
        first.scenario, first.t0, first.phase, first.kind,
    )  # fmt: skip


def phase_metrics(f: Forecasts, horizons=HORIZONS) -> dict:
    """Per-horizon and trajectory metrics of every non-empty group of :data:`GROUPS`."""
    out = {}
    for name in GROUPS:
        idx = f.group(name)
        if not idx:
            continue
        g = f.select(idx)
        out[name] = {
            "per_horizon": horizon_metrics(
                g.loc, g.scale, g.samples, g.y, g.mask, g.lead, horizons
            ),
            "trajectory": trajectory_metrics(g.loc, g.scale, g.samples, g.y, g.mask),
        }
    return out


def _calibration(f: Forecasts, horizons, loc=None, scale=None, iso=None) -> dict:
    loc = f.loc if loc is None else loc
    scale = f.scale if scale is None else scale
    out = {}
    for h in horizons:
        j = horizon_index(f.lead, h)
        if j is None or not f.mask[:, j].any():
            continue
        m = f.mask[:, j]
        pit = pit_values(loc[:, m, j], scale[:, m, j], f.y[m, j]).numpy()  # [n, d]
        r = {}
        for a, axis in enumerate(AXES):
            p = pit[:, a]
            if iso is not None:
                p = iso.transform((h, a), p)
            for c in COVERAGE_LEVELS:
                r[f"coverage_{int(c * 100)}_{axis}"] = float(np.mean(np.abs(p - 0.5) <= c / 2))
            r[f"qce_{axis}"] = quantile_calibration_error(torch.as_tensor(p, dtype=torch.float))
            if axis == "lateral":  # the reliability diagram: observed at each nominal level
                r["reliability_lateral"] = [
                    float(np.mean(np.abs(p - 0.5) <= c / 2)) for c in RELIABILITY_LEVELS
                ]
        out[h] = r
    return out


def scores(f: Forecasts, horizons=HORIZONS) -> dict:
    """Accuracy and calibration numbers of forecasts, overall and by phase (no recalibration,
    no ArviZ): the part of :func:`evaluate` that tuning and seed sweeps need."""
    return {
        "per_horizon": horizon_metrics(f.loc, f.scale, f.samples, f.y, f.mask, f.lead, horizons),
        "trajectory": trajectory_metrics(f.loc, f.scale, f.samples, f.y, f.mask),
        "per_phase": phase_metrics(f, horizons),
    }


def _intent(f: Forecasts, tasks) -> dict | None:
    """The calibration of the forecasts' lane-change probabilities 3 s ahead
    (:func:`~arnp_pyro.inference.intent_calibration.intent_of_forecasts`), None where no
    forecast reaches 3 s."""
    from .intent_calibration import intent_of_forecasts

    if horizon_index(f.lead, 3.0) is None or f.kind is None:
        return None
    return intent_of_forecasts(f, tasks, 3.0)


def conditional_coverage(f: Forecasts, fv: Forecasts, test_tasks, val_tasks, conformal,
                         seed: int = 0, level: float = 0.9) -> dict:  # fmt: skip
    """Coverage where it matters, at 3 s: on crossings and keeps apart
    (:func:`~arnp_pyro.inference.conditional.manoeuvre_scores`) and in each group known at t0
    (:class:`~arnp_pyro.inference.conditional.MondrianConformal`'s), for the forecasts as the
    model gives them, under the marginal split-conformal factors ``conformal`` [Nt, d] and
    under the Mondrian ones fitted on the validation forecasts ``fv``."""
    from .conditional import MondrianConformal, group_coverage, manoeuvre_scores, t0_features

    mc = MondrianConformal.fit(fv, t0_features(val_tasks, fv), level)
    xt = t0_features(test_tasks, f)
    groups = mc.groups(xt)
    variants = {"none": f}
    if torch.isfinite(conformal).all():
        variants["conformal"] = spread_scaled(f, conformal)
    if torch.isfinite(mc.factors_of(xt)).all():
        variants["mondrian"] = mc.apply(f, xt)
    return {
        "fit": mc.describe(),
        "manoeuvre": {k: manoeuvre_scores(v, 3.0, seed) for k, v in variants.items()},
        "groups": {k: group_coverage(v, groups, 3.0, level, seed) for k, v in variants.items()},
    }


def evaluate(
    model, test_tasks, val_tasks=None, num_samples: int = 32, seed: int = 0, horizons=HORIZONS
) -> dict:
    """Metrics per horizon, trajectory metrics and calibration before/after recalibration."""
    f = collect(model, test_tasks, num_samples, seed)
    res = {**scores(f, horizons), "calibration": {"before": _calibration(f, horizons)}}
    res["intent_3s"] = _intent(f, test_tasks)
    if val_tasks is not None and len(val_tasks.eval_pairs):
        fv = collect(model, val_tasks, num_samples, seed + 7919)
        factors = fit_variance_scaling(fv.loc, fv.scale, fv.y, fv.mask)
        lo, sc = apply_variance_scaling(f.loc, f.scale, factors)
        after_var = horizon_metrics(lo, sc, f.samples, f.y, f.mask, f.lead, horizons)
        iso = IsotonicCalibrator()
        for h in horizons:
            j = horizon_index(fv.lead, h)
            if j is None:
                continue
            m = fv.mask[:, j]
            pv = pit_values(fv.loc[:, m, j], fv.scale[:, m, j], fv.y[m, j]).numpy()
            for a in range(len(AXES)):
                iso.fit((h, a), pv[:, a])
        res["calibration"]["variance_scaled"] = {
            h: {k: v for k, v in r.items() if k.startswith(("coverage", "qce", "nll", "sharp"))}
            for h, r in after_var.items()
        }
        res["calibration"]["isotonic"] = _calibration(f, horizons, iso=iso)
        # split-conformal at 90 %: per target frame and axis, the spread factor whose central
        # 90 % interval covers a new validation-like outcome with probability >= 0.9
        conf = fit_coverage_scaling(fv.loc, fv.scale, fv.y, fv.mask, 0.9)
        lo, sc = apply_variance_scaling(f.loc, f.scale, conf)
        after_conf = horizon_metrics(lo, sc, f.samples, f.y, f.mask, f.lead, horizons)
        res["calibration"]["conformal_90"] = {
            h: {k: v for k, v in r.items() if k.startswith(("coverage", "qce", "nll", "sharp"))}
            for h, r in after_conf.items()
        }
        res["calibration"]["conformal_factors"] = {
            h: conf[horizon_index(f.lead, h)].tolist()
            for h in horizons
            if horizon_index(f.lead, h) is not None
        }
        res["calibration"]["conditional_3s"] = conditional_coverage(
            f, fv, test_tasks, val_tasks, conf, seed
        )
        res["calibration"]["variance_factors"] = {
            h: factors[horizon_index(f.lead, h)].tolist()
            for h in horizons
            if horizon_index(f.lead, h) is not None
        }
    # ArviZ's 90 % equal-tailed and highest-density interval widths of the predictive samples
    # (on at most 500 forecasts, chosen with a fixed seed: the HDI search sorts every sample set)
    keep = torch.randperm(f.y.shape[0], generator=torch.Generator().manual_seed(seed))[:500]
    dt = to_datatree(
        f.samples[:, keep],
        f.y[keep],
        f.mask[keep],
        f.lead[keep],
        horizons=tuple(h for h in horizons if h < 5),
    )
    res["arviz_intervals_90"] = interval_summary(dt, 0.9)
    res["_forecasts"] = f
    return res
