"""Decoders p(y_T | h_T, r*, z): a Gaussian per target point, or a mixture of K Gaussians."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.functional import softplus

from .mlp import MLP

__all__ = ["GaussianDecoder", "MixtureGaussianDecoder"]


class GaussianDecoder(nn.Module):
    """MLP from the concatenated inputs to (loc, scale);
    ``scale = min_scale + (1 - min_scale) softplus(.)``.

    ``min_scale`` (default 0.01, in normalised output units) is the documented floor that keeps
    the likelihood bounded when a model becomes overconfident; 0.1 gives the reference ANP's
    ``0.1 + 0.9 softplus(.)``.
    """

    def __init__(
        self,
        in_dim: int,
        y_dim: int = 2,
        hidden=(128, 128),
        min_scale: float = 0.01,
        dropout: float = 0.0,
        n_out: int | None = None,
    ):
        super().__init__()
        # n_out: the trunk's outputs per point, for subclasses (default 2d: loc and scale)
        self.net = MLP(in_dim, tuple(hidden), n_out or 2 * y_dim, dropout=dropout)
        if not 0.0 <= min_scale < 1.0:
            raise ValueError(f"min_scale must be in [0, 1), got {min_scale}")
        self.min_scale = min_scale
        self.y_dim = y_dim

    def _trunk(self, *parts: torch.Tensor) -> torch.Tensor:
        """parts broadcast to [..., Nt, *], concatenated -> the MLP's outputs [..., Nt, n_out].

        The first layer of the MLP on the concatenation is the sum of its blocks applied to each
        part at the part's own shape, ``W [x_1; ...; x_k] + b = sum_i W_i x_i + b``: with S
        samples of z ([S, B, 1, dz]) beside h_T and r* ([B, Nt, *]) the wide product is taken
        once per target, not S times (the same function and parameters as the plain MLP)."""
        shape = torch.broadcast_shapes(*(p.shape[:-1] for p in parts))
        first = self.net[0]  # nn.Linear(in_dim, hidden[0])
        h, o = first.bias, 0
        for p in parts:
            k = p.shape[-1]
            h = h + p @ first.weight[:, o : o + k].T  # [..., h0] at the part's own shape
            o += k
        if o != first.in_features:
            raise ValueError(f"decoder inputs have {o} features, expected {first.in_features}")
        out = h.expand(*shape, h.shape[-1])
        for layer in list(self.net)[1:]:  # the rest of the MLP
            out = layer(out)
        return out  # [..., Nt, out_features]

    def _scale(self, raw: torch.Tensor) -> torch.Tensor:
        return self.min_scale + (1.0 - self.min_scale) * softplus(raw)

    def forward(self, *parts: torch.Tensor):
        out = self._trunk(*parts)  # [..., Nt, 2d]
        loc, raw = out[..., : self.y_dim], out[..., self.y_dim :]
        return loc, self._scale(raw)


class MixtureGaussianDecoder(GaussianDecoder):
    """K modes: per target point a Gaussian for each mode and the modes' logits.

    The same MLP trunk as :class:`GaussianDecoder`, with ``K (2d + 1)`` outputs per point.
    ``per_point=False`` makes a mode a whole-trajectory hypothesis (keep the lane, change to
    one side, ...): its logits are one per task, the masked mean over the task's valid target
    points of the per-point logits, so padded targets (``mask`` False) do not move them.
    ``per_point=True`` keeps the logits of each point (a mixture density network per point).
    """

    def __init__(
        self,
        in_dim: int,
        y_dim: int = 2,
        n_modes: int = 2,
        hidden=(128, 128),
        min_scale: float = 0.01,
        dropout: float = 0.0,
        per_point: bool = False,
    ):
        if not isinstance(n_modes, int) or isinstance(n_modes, bool) or n_modes < 2:
            raise ValueError(
                f"MixtureGaussianDecoder: n_modes must be an integer >= 2, got {n_modes!r}"
            )
        super().__init__(in_dim, y_dim, hidden, min_scale, dropout, n_out=n_modes * (2 * y_dim + 1))
        self.n_modes = n_modes
        self.per_point = per_point

    def forward(self, *parts: torch.Tensor, mask: torch.Tensor | None = None):
        """parts as for :class:`GaussianDecoder`, mask [B, Nt] (None: every point valid) ->
        logits [..., B, K] ([..., B, Nt, K] per point), loc and scale [..., B, Nt, K, d]."""
        K, d = self.n_modes, self.y_dim
        out = self._trunk(*parts)  # [..., B, Nt, K(2d+1)]
        logit_pt = out[..., :K]  # [..., B, Nt, K]
        rest = out[..., K:].unflatten(-1, (K, 2 * d))  # [..., B, Nt, K, 2d]
        if self.per_point:
            logits = logit_pt
        elif mask is None:
            logits = logit_pt.mean(-2)  # [..., B, K]
        else:
            w = mask.to(out.dtype)[..., None]  # [B, Nt, 1]
            logits = (logit_pt * w).sum(-2) / w.sum(-2).clamp_min(1.0)  # [..., B, K]
        return logits, rest[..., :d], self._scale(rest[..., d:])
