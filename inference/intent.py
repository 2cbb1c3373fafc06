"""Intent: does a model's predictive distribution put its mass on the side the vehicle then takes?

At t0 = -2 s (two seconds before the crossing of a lane change; the same instant of a
lane-keeping window) a change to the left, a change to the right and lane keeping are all still
possible under the ``causal`` protocol. For each forecast made at that instant the predictive
mixture of its S Gaussian components gives, exactly (no sampling), the probability that the
lateral offset ``horizon_s`` ahead is

* ``left``: below ``-threshold`` (left is negative lateral offset),
* ``keep``: within ``threshold`` of where the vehicle was at t0,
* ``right``: above ``+threshold``.

:func:`intent_summary` reports the mean mass on the true outcome (overall and per outcome) and
how often the outcome with the most mass is the true one; :func:`intent_samples` draws from the
mixtures for :func:`arnp_pyro.plotting.plot_intent`. ``mass_correct`` is the mean over the
outcomes present, so that the many lane keepings do not dominate: a model that predicts no
lateral motion at all scores one third. Constant velocity scores more, since at t0 = -2 s many
changes have begun to move sideways (on the simulator's test set it scored 0.65): it is the
floor a model that claims to see intent must beat.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from arnp_pyro.tables import markdown_table, num

from .forecasts import Forecasts
from .metrics import horizon_index
from .predict import mixture_draws

__all__ = [
    "OUTCOMES",
    "INTENT_T0",
    "pairs_at_t0",
    "side_masses",
    "intent_summary",
    "intent_samples",
    "intent_lines",
    "plot_intent_of",
]

OUTCOMES = ("left", "keep", "right")
INTENT_T0 = -2.0


def pairs_at_t0(tasks, t0: float = INTENT_T0) -> list:
    """The evaluation pairs of a TaskSet whose forecast is made at ``t0``."""
    t = tasks.tensors.t
    return [(m, k) for m, k in tasks.eval_pairs if abs(float(t[m, k]) - t0) < 1e-6]


def at_t0(f: Forecasts, t0: float = INTENT_T0) -> list[int]:
    """Positions of the forecasts made at ``t0`` (seconds from the crossing)."""
    if f.t0 is None or f.kind is None:
        raise ValueError("intent needs forecasts with t0 and kind (collect() gives both)")
    return [i for i, t in enumerate(f.t0.tolist()) if abs(t - t0) < 1e-6]


def side_masses(f: Forecasts, horizon_s: float = 3.0, threshold: float = 0.5) -> torch.Tensor:
    """[B, 3] predictive probabilities of (left, keep, right) at ``horizon_s`` ahead."""
    if threshold <= 0:
        raise ValueError(f"threshold must be > 0 m, got {threshold}")
    j = horizon_index(f.lead, horizon_s)
    if j is None:
        raise ValueError(
            f"no target frame {horizon_s} s ahead (leads up to {float(f.lead.max())} s)"
        )
    loc, scale = f.loc[:, :, j, 0], f.scale[:, :, j, 0]  # [S, B] lateral
    d = torch.distributions.Normal(loc, scale, validate_args=False)
    p_left = d.cdf(torch.full_like(loc, -threshold)).mean(0)  # [B]
    p_right = (1 - d.cdf(torch.full_like(loc, threshold))).mean(0)  # [B]
    return torch.stack([p_left, 1 - p_left - p_right, p_right], -1)  # [B, 3]


def intent_summary(
    f: Forecasts, t0: float = INTENT_T0, horizon_s: float = 3.0, threshold: float = 0.5
) -> dict:
    """Mass on the true outcome and top-outcome accuracy of the forecasts made at ``t0``."""
    idx = at_t0(f, t0)
    out = {"t0": t0, "horizon_s": horizon_s, "threshold_m": threshold, "n": {}, "by_outcome": {}}
    if not idx:
        return {**out, "mass_correct": None, "accuracy": None}
    sub = f.select(idx)
    m = side_masses(sub, horizon_s, threshold)  # [n, 3]
    truth = torch.tensor([OUTCOMES.index(k) for k in sub.kind])  # [n]
    correct = m.gather(1, truth[:, None])[:, 0]  # [n]
    for k, name in enumerate(OUTCOMES):
        sel = truth == k
        out["n"][name] = int(sel.sum())
        out["by_outcome"][name] = float(correct[sel].mean()) if sel.any() else None
    # mean over outcomes present, so that the many lane keepings do not dominate
    per = [v for v in out["by_outcome"].values() if v is not None and not math.isnan(v)]
    out["mass_correct"] = float(np.mean(per))
    out["accuracy"] = float((m.argmax(1) == truth).float().mean())
    return out


def intent_samples(
    f: Forecasts, t0: float = INTENT_T0, horizon_s: float = 3.0, n: int = 200, seed: int = 0
) -> dict:
    """``outcome -> array`` of draws of the lateral offset ``horizon_s`` ahead, pooled over the
    forecasts made at ``t0`` with that true outcome (``n`` draws each)."""
    idx = at_t0(f, t0)
    if not idx:
        return {}
    sub = f.select(idx)
    j = horizon_index(sub.lead, horizon_s)
    draws = mixture_draws(sub.loc[:, :, j : j + 1], sub.scale[:, :, j : j + 1], n, seed)
    lat = draws[:, :, 0, 0]  # [n, B]
    res = {}
    for i, kind in enumerate(sub.kind):
        res.setdefault(kind, []).append(lat[:, i].numpy())
    return {k: np.concatenate(v) for k, v in res.items()}


def intent_lines(summaries: dict, where: str = "", figure: str | None = "intent.png",
                 level="##") -> list:  # fmt: skip
    """A report section: one row per model of :func:`intent_summary` results (naming the
    ``figure`` that shows them, where one was drawn)."""
    if not summaries:
        return []
    first = next(iter(summaries.values()))
    if first.get("mass_correct") is None:
        return []

    lines = [
        "",
        f"{level} Intent: forecasts at t0 = {first['t0']:g} s, lateral offset "
        f"{first['horizon_s']:g} s ahead" + (f" ({where})" if where else ""),
        "",
        f"Predictive probability of the true outcome: left below -{first['threshold_m']:g} m, "
        f"keep within ±{first['threshold_m']:g} m, right above; forecasts {first['n']}. "
        "'balanced' is the mean over the outcomes (one third for a model predicting no lateral "
        "motion; constant velocity, which extrapolates the motion begun by t0, is the floor); "
        "'top = truth' how often the outcome with the most mass is the true one."
        + (f" Figure: `{figure}`." if figure else ""),
        "",
    ]
    rows = [
        [m, num(v["mass_correct"], 2)]
        + [num(v["by_outcome"].get(k), 2) for k in ("left", "keep", "right")]
        + [num(v["accuracy"], 2)]
        for m, v in summaries.items()
    ]
    header = ("model", "balanced", "left", "keep", "right", "top = truth")
    return [*lines, *markdown_table(header, rows), ""]


def plot_intent_of(forecasts: dict, path, title: str, seed: int = 0) -> bool:
    """:func:`arnp_pyro.plotting.plot_intent` of ``model -> Forecasts``; False (nothing drawn)
    when no forecast is made at t0 = -2 s."""
    from arnp_pyro.plotting import plot_intent

    samples = {}
    for name, f in forecasts.items():
        for kind, draws in intent_samples(f, seed=seed).items():
            samples.setdefault(kind, {})[name] = draws
    if not samples:
        return False
    plot_intent(samples, path, title=title)
    return True
