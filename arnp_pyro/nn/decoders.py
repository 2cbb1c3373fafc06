"""Decoder p(y_T | h_T, r*, z): a Gaussian per target point."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.functional import softplus

from .mlp import MLP

__all__ = ["GaussianDecoder"]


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
    ):
        super().__init__()
        self.net = MLP(in_dim, tuple(hidden), 2 * y_dim, dropout=dropout)
        if not 0.0 <= min_scale < 1.0:
            raise ValueError(f"min_scale must be in [0, 1), got {min_scale}")
        self.min_scale = min_scale
        self.y_dim = y_dim

    def forward(self, *parts: torch.Tensor):
        """parts broadcast to [..., Nt, *] and are concatenated -> loc, scale [..., Nt, d].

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
        loc, raw = out[..., : self.y_dim], out[..., self.y_dim :]
        return loc, self.min_scale + (1.0 - self.min_scale) * softplus(raw)
