"""Coverage conditional on what is known at t0: Mondrian split-conformal recalibration.

Marginal split-conformal (``calibration="conformal"``) makes the 90 % intervals hold 90 % of
the outcomes over all forecasts together; on real traffic that leaves them too wide on lane
keeping and too narrow where the ego is moving sideways. Mondrian split-conformal (Vovk et al.,
*Algorithmic Learning in a Random World*, 2005) fits one conformal factor per *group*, the
groups cut from features that are known at t0, so that each group's coverage reaches the level
(for outcomes exchangeable with the validation ones of that group), not only their mean.

The features (:func:`t0_features`), each computed from the task's inputs alone (never from a
target, so the groups cannot move when the future changes; ``tests/test_conditional.py``):

* ``lateral_speed``: |lateral speed| of the ego at t0 (m/s), its causal velocity;
* ``lane_offset``: |distance of the ego's front centre from its lane's centre| at t0 (m), from
  the scenario's lane geometry (NaN where the source has none: a group of its own);
* ``p_change``: the model's predicted probability that the ego's lateral offset 3 s ahead is
  more than half a metre from where it is at t0 (:func:`~arnp_pyro.inference.intent.
  side_masses`), a function of the predictive, so known at t0 too (left out where the
  forecasts do not reach 3 s).

A feature is cut into ``n_bins`` bins at the quantiles of its validation values; groups are the
crossings of the features' bins. A group with fewer than ``min_group`` validation forecasts
takes the factor of all validation forecasts together (the marginal one).

What no recalibration can give: coverage *given the outcome* (on the forecasts whose horizon
turned out to hold a crossing) is not a group known at t0. It holds only as far as the groups
separate the coming changes from lane keeping; the report gives it beside the groups'.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .compare import coverage_bootstrap
from .forecasts import Forecasts, spread_scaled
from .intent import side_masses
from .metrics import horizon_index, horizon_metrics
from .recalibration import fit_coverage_scaling

__all__ = [
    "GROUPS",
    "forecast_group",
    "manoeuvre_scores",
    "T0_FEATURES",
    "DEFAULT_BY",
    "t0_features",
    "marking_gaps",
    "MondrianConformal",
    "group_coverage",
]

T0_FEATURES = ("lateral_speed", "lane_offset", "p_change")
DEFAULT_BY = ("lateral_speed", "p_change")
MIN_GROUP = 100
#: the forecast groups of :func:`manoeuvre_scores`: all, those whose horizon holds the crossing,
#: and lane keeping
GROUPS = ("all", "crossing", "keep")


def forecast_group(f: Forecasts, name: str) -> Forecasts | None:
    """The forecasts of ``f`` in group ``name`` (``all`` or a phase); None where it has none."""
    if name == "all":
        return f
    idx = f.group(name)
    return f.select(idx) if idx else None


def manoeuvre_scores(f: Forecasts, horizon_s: float = 3.0, seed: int = 0) -> dict:
    """{group of :data:`GROUPS`: lateral RMSE, NLL (lateral), 90 % and 50 % coverage with
    their 95 % intervals over scenarios, mean 90 % interval width, forecasts, scenarios} at
    ``horizon_s``: coverage on the manoeuvre and on lane keeping, apart."""
    out = {}
    for g in GROUPS:
        sub = forecast_group(f, g)
        if sub is None:
            continue
        h = horizon_metrics(sub.loc, sub.scale, sub.samples, sub.y, sub.mask, sub.lead,
                            (horizon_s,)).get(horizon_s)  # fmt: skip
        if h is None:
            continue
        c90 = coverage_bootstrap(sub, horizon_s, 0.9, seed=seed)
        c50 = coverage_bootstrap(sub, horizon_s, 0.5, seed=seed)
        out[g] = {
            "lateral_rmse": h["lateral_rmse"],
            "nll_lateral": h["nll_lateral"],
            "coverage_90": h["coverage_90"],
            "coverage_90_ci95": c90["ci95"],
            "coverage_50": h["coverage_50"],
            "coverage_50_ci95": c50["ci95"],
            "width_90": h["sharpness_90_lateral"],
            "n_forecasts": c90["n_forecasts"],
            "n_scenarios": c90["n_scenarios"],
        }
    return out


def _lane_geometry(tasks, ids: list) -> tuple[np.ndarray, np.ndarray]:
    """(lane_x0, lane_width) of each scenario id (NaN where the source has no geometry)."""
    sc = tasks.scenarios.set_index("scenario_id")
    x0 = sc["lane_x0"].reindex(ids).to_numpy(float)
    w = sc["lane_width"].reindex(ids).to_numpy(float)
    return x0, np.where(w > 0, w, np.nan)


def _ego_t0(tasks, pairs, batch_size: int = 1024):
    """(ego [B, 4] x, y, vx, vy at t0, lane_x0 [B], lane_width [B]) of the tasks ``pairs``, from
    batches built without targets."""
    ego, x0, w = [], [], []
    for i in range(0, len(pairs), batch_size):
        b = tasks.batch(pairs[i : i + batch_size], with_targets=False)
        ego.append(b.ego_state_t0.double().numpy())
        g = _lane_geometry(tasks, b.scenario)
        x0.append(g[0])
        w.append(g[1])
    return np.concatenate(ego), np.concatenate(x0), np.concatenate(w)


def marking_gaps(tasks, pairs=None) -> np.ndarray:
    """[B, 2] the distances (m) from the ego's front centre at t0 to the marking on its left and
    on its right, from the scenario's lane geometry (half of
    :data:`~arnp_pyro.data.schema.LANE_WIDTH` each where the source has none)."""
    from arnp_pyro.data.schema import LANE_WIDTH

    pairs = tasks.eval_pairs if pairs is None else pairs
    ego, x0, w = _ego_t0(tasks, pairs)
    rel = ego[:, 0] - x0
    left = rel - np.floor(rel / w) * w
    gaps = np.stack([left, w - left], -1)
    return np.where(np.isnan(gaps), LANE_WIDTH / 2, gaps)


def t0_features(tasks, forecasts: Forecasts | None = None, pairs=None) -> dict:
    """{feature of :data:`T0_FEATURES`: [B] array} of the evaluation tasks ``pairs`` (default:
    ``tasks.eval_pairs``, the order of :func:`~arnp_pyro.inference.evaluate.collect`), from the
    inputs alone (batches built without targets). ``p_change`` needs ``forecasts`` (of the same
    tasks) and is left out without them."""
    pairs = tasks.eval_pairs if pairs is None else pairs
    ego, x0, w = _ego_t0(tasks, pairs)  # ego [B, 4] x, y, vx, vy at t0 (road frame)
    rel = ego[:, 0] - x0
    out = {
        "lateral_speed": np.abs(ego[:, 2]),
        "lane_offset": np.abs(rel - (np.floor(rel / w) + 0.5) * w),
    }
    if forecasts is not None and horizon_index(forecasts.lead, 3.0) is not None:
        if forecasts.y.shape[0] != len(pairs):
            raise ValueError(
                f"t0_features: {forecasts.y.shape[0]} forecasts for {len(pairs)} tasks"
            )
        keep = side_masses(forecasts, 3.0)[:, 1].double().numpy()  # [B]
        out["p_change"] = 1.0 - keep
    return out


def _bins(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin index of each value (``-1`` for NaN)."""
    idx = np.searchsorted(edges, values, side="right")
    return np.where(np.isnan(values), -1, idx)


@dataclass
class MondrianConformal:
    """Split-conformal spread factors [Nt, d] per group of forecasts known at t0."""

    level: float
    by: tuple
    edges: dict  # feature -> inner bin edges (validation quantiles)
    factors: dict  # group key -> [Nt, d] tensor
    pooled: torch.Tensor  # [Nt, d] the factor of every validation forecast together
    counts: dict = field(default_factory=dict)  # group key -> validation forecasts

    @classmethod
    def fit(cls, f: Forecasts, features: dict, level: float = 0.9, by=DEFAULT_BY,
            n_bins: int = 3, min_group: int = MIN_GROUP) -> MondrianConformal:  # fmt: skip
        """Fit on validation forecasts ``f`` and their :func:`t0_features` (the default
        ``by`` without ``p_change`` where the forecasts do not reach 3 s)."""
        if by is DEFAULT_BY:
            by = tuple(k for k in by if k in features)
        missing = [k for k in by if k not in features]
        if missing or not by:
            raise ValueError(f"by: features {missing or list(by)} are not of {sorted(features)}")
        if n_bins < 1:
            raise ValueError(f"n_bins must be >= 1, got {n_bins}")
        edges = {}
        for k in by:
            v = features[k][~np.isnan(features[k])]
            qs = np.quantile(v, np.linspace(0, 1, n_bins + 1)[1:-1]) if len(v) else np.array([])
            edges[k] = np.unique(qs)
        pooled = fit_coverage_scaling(f.loc, f.scale, f.y, f.mask, level)
        out = cls(level, tuple(by), edges, {}, pooled)
        keys = out.groups(features)
        for g in sorted(set(keys)):
            idx = [i for i, k in enumerate(keys) if k == g]
            out.counts[g] = len(idx)
            if len(idx) < min_group:
                continue
            s = f.select(idx)
            fac = fit_coverage_scaling(s.loc, s.scale, s.y, s.mask, level)
            out.factors[g] = torch.where(torch.isfinite(fac), fac, pooled)
        return out

    def groups(self, features: dict) -> list[str]:
        """The group of each forecast: ``feature:bin`` for each feature of ``by``."""
        cols = [_bins(np.asarray(features[k], float), self.edges[k]) for k in self.by]
        return ["|".join(f"{k}:{'na' if b < 0 else b}" for k, b in zip(self.by, row, strict=True))
                for row in zip(*cols, strict=True)]  # fmt: skip

    def factors_of(self, features: dict) -> torch.Tensor:
        """[B, Nt, d] the factor of each forecast's group (the pooled one where its group had
        too few validation forecasts or was not seen)."""
        return torch.stack([self.factors.get(g, self.pooled) for g in self.groups(features)])

    def apply(self, f: Forecasts, features: dict) -> Forecasts:
        """``f`` with each forecast's spread scaled by its group's factor."""
        fac = self.factors_of(features)
        if not torch.isfinite(fac).all():
            raise ValueError(
                f"calibration='mondrian': too few validation forecasts for level {self.level}"
            )
        return spread_scaled(f, fac.to(f.loc.dtype))

    def describe(self) -> dict:
        """The fit as JSON data: edges, validation counts, which groups have their own factor."""
        return {
            "level": self.level,
            "by": list(self.by),
            "edges": {k: [float(x) for x in v] for k, v in self.edges.items()},
            "validation_forecasts": dict(self.counts),
            "own_factor": sorted(self.factors),
        }


def group_coverage(f: Forecasts, groups: list[str], horizon_s: float = 3.0,
                   level: float = 0.9, seed: int = 0) -> dict:  # fmt: skip
    """{group: coverage of the lateral central ``level`` interval at ``horizon_s``, its 95 %
    interval over scenarios, forecasts and scenarios} of every group of ``f``."""
    out = {}
    for g in sorted(set(groups)):
        idx = [i for i, k in enumerate(groups) if k == g]
        c = coverage_bootstrap(f.select(idx), horizon_s, level, seed=seed)
        if c is not None:
            out[g] = c
    return out
