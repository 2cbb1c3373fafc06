"""The forecasts of a task set as tensors (:class:`Forecasts`), and the one transform of their
spread every recalibration applies (:func:`spread_scaled`): what evaluation, recalibration,
conditional coverage and intent read, apart from how they are made (``evaluate.collect``)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from .recalibration import apply_variance_scaling

__all__ = ["Forecasts", "spread_scaled"]


@dataclass
class Forecasts:
    loc: torch.Tensor  # [S, B, Nt, d] metres
    scale: torch.Tensor  # [S, B, Nt, d]
    samples: torch.Tensor  # [S, B, Nt, d]
    y: torch.Tensor  # [B, Nt, d]
    mask: torch.Tensor  # [B, Nt]
    lead: torch.Tensor  # [B, Nt]
    scenario: list
    t0: torch.Tensor | None = None  # [B] s
    phase: list | None = None  # [B] crossing / before / after / keep
    kind: list | None = None  # [B] left / right / keep

    def select(self, idx) -> Forecasts:
        """The forecasts at positions ``idx`` (a list of ints)."""
        i = torch.as_tensor(idx, dtype=torch.long)
        pick = lambda v: None if v is None else [v[k] for k in idx]  # noqa: E731
        return Forecasts(
            self.loc[:, i],
            self.scale[:, i],
            self.samples[:, i],
            self.y[i],
            self.mask[i],
            self.lead[i],
            pick(self.scenario),
            None if self.t0 is None else self.t0[i],
            pick(self.phase),
            pick(self.kind),
        )

    def group(self, name: str) -> list[int]:
        """Positions of the forecasts of a group of :data:`~arnp_pyro.inference.evaluate.GROUPS`."""
        phase, _, side = name.partition("_")
        return [
            i
            for i, (p, k) in enumerate(zip(self.phase, self.kind, strict=True))
            if p == phase and (not side or k == side)
        ]


def spread_scaled(f: Forecasts, factors: torch.Tensor) -> Forecasts:
    """``f`` with its mixture's spread around the mean scaled by ``factors`` [Nt, d]:
    components and samples alike (a sample of the scaled mixture is the mean plus the factor
    times a sample's distance from it)."""
    lo, sc = apply_variance_scaling(f.loc, f.scale, factors)
    mean = f.loc.mean(0, keepdim=True)  # [1, B, Nt, d]
    return replace(f, loc=lo, scale=sc, samples=mean + factors.to(mean) * (f.samples - mean))
