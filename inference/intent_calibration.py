"""Are a forecaster's probabilities of a lane change calibrated?

For every forecast the predictive gives the probability that the ego has crossed the marking to
its left, crossed the one to its right, or neither, ``horizon_s`` (3 s) after t0: the mass of
the predictive lateral offset beyond each marking (:func:`crossing_masses`). The markings'
distances are known at t0 (the ego's position in its lane, from the scenario's geometry:
:func:`~arnp_pyro.inference.conditional.marking_gaps`). The outcome is the manoeuvre within the
same time (:func:`~arnp_pyro.data.tasks.manoeuvre_of` with ``horizon_s``: the change's side
where the crossing falls within it, keep otherwise).

:func:`intent_calibration` bins each class's probabilities (10 equal-width bins) and reports
the expected calibration error of each class, ``sum_b n_b / n |mean p_b - frequency_b|``, their
mean over left / keep / right (the number the manoeuvre issue holds to at most 0.05), and the
reliability table a diagram is drawn from. Any model with a predictive mixture is scored the
same way, the unimodal ARNP of the paper as much as the manoeuvre-mode one.
"""

from __future__ import annotations

import numpy as np
import torch

from arnp_pyro.data.tasks import MANOEUVRES, manoeuvre_of

from .conditional import marking_gaps
from .forecasts import Forecasts
from .metrics import horizon_index

__all__ = ["crossing_masses", "intent_outcomes", "intent_calibration", "intent_of_forecasts"]

N_BINS = 10


def crossing_masses(f: Forecasts, gaps: np.ndarray, horizon_s: float = 3.0) -> torch.Tensor:
    """[B, 3] predictive probabilities of (left, keep, right) ``horizon_s`` after t0: the mass
    of the lateral offset below ``-gaps[:, 0]`` (past the left marking) and above
    ``gaps[:, 1]`` (the right one), from the mixture's Gaussians exactly."""
    j = horizon_index(f.lead, horizon_s)
    if j is None:
        raise ValueError(f"no target frame {horizon_s} s ahead")
    loc, scale = f.loc[:, :, j, 0].double(), f.scale[:, :, j, 0].double()  # [S, B]
    g = torch.as_tensor(gaps, dtype=torch.double)  # [B, 2]
    d = torch.distributions.Normal(loc, scale, validate_args=False)
    p_left = d.cdf(-g[:, 0].expand_as(loc)).mean(0)
    p_right = (1 - d.cdf(g[:, 1].expand_as(loc))).mean(0)
    return torch.stack([p_left, (1 - p_left - p_right).clamp_min(0), p_right], -1)


def intent_outcomes(f: Forecasts, horizon_s: float = 3.0) -> np.ndarray:
    """[B] index into :data:`~arnp_pyro.data.tasks.MANOEUVRES` of each forecast's manoeuvre
    within ``horizon_s`` of t0 (the crossing is at t = 0 of its scenario)."""
    if f.t0 is None or f.kind is None:
        raise ValueError("intent needs forecasts with t0 and kind (collect() gives both)")
    got = [manoeuvre_of(k, float(t), horizon_s) for k, t in zip(f.kind, f.t0.tolist(),
                                                                 strict=True)]  # fmt: skip
    return np.asarray([MANOEUVRES.index(k) for k in got])


def intent_calibration(probs, outcomes, n_bins: int = N_BINS) -> dict:
    """Expected calibration error of each class (and their mean) and the reliability table
    (per class and bin: mean probability, observed frequency, forecasts)."""
    p = np.asarray(probs, float)
    y = np.asarray(outcomes)
    edges = np.linspace(0, 1, n_bins + 1)
    out = {"n": int(len(y)), "ece": {}, "reliability": {}, "frequency": {}}
    for c, name in enumerate(MANOEUVRES):
        pc, hit = p[:, c], (y == c).astype(float)
        b = np.clip(np.searchsorted(edges, pc, side="right") - 1, 0, n_bins - 1)
        rows, err = [], 0.0
        for k in range(n_bins):
            sel = b == k
            if not sel.any():
                continue
            mp, fr = float(pc[sel].mean()), float(hit[sel].mean())
            err += sel.sum() / len(y) * abs(mp - fr)
            rows.append({"mean_probability": mp, "frequency": fr, "n": int(sel.sum())})
        out["ece"][name] = float(err)
        out["reliability"][name] = rows
        out["frequency"][name] = float(hit.mean())
    out["ece_mean"] = float(np.mean(list(out["ece"].values())))
    return out


def intent_of_forecasts(f: Forecasts, tasks, horizon_s: float = 3.0) -> dict:
    """:func:`intent_calibration` of the forecasts ``f`` of ``tasks`` (its evaluation tasks, in
    order) at ``horizon_s``."""
    probs = crossing_masses(f, marking_gaps(tasks), horizon_s)
    return {
        "horizon_s": horizon_s,
        **intent_calibration(probs.numpy(), intent_outcomes(f, horizon_s)),
    }
