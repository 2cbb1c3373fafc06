"""Encoders: the recurrent window encoder Φ (eq. 1), the latent path s(H, Y) and the
deterministic attentive path r*(H_C, Y_C, H_T) (eq. 2)."""

from __future__ import annotations

import torch
from torch import nn

from .attention import Attention
from .mlp import MLP

__all__ = ["WindowEncoder", "LatentEncoder", "DeterministicEncoder", "masked_mean"]


def masked_mean(r: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of r [..., N, D] over valid points mask [..., N]; zeros for an empty set."""
    w = mask.to(r.dtype)[..., None]  # [..., N, 1]
    return (r * w).sum(-2) / w.sum(-2).clamp_min(1.0)  # [..., D]


class WindowEncoder(nn.Module):
    """Φ of eq. 1: a GRU or LSTM over each L-frame window, all windows in one batched call.

    Input ``x [..., N, L, F]`` (absent entries are 0 with a 0 presence flag), output
    ``h [..., N, H]``: the last hidden state of each window.
    """

    def __init__(self, n_features: int, hidden: int = 64, cell: str = "gru", layers: int = 1):
        super().__init__()
        if cell not in ("gru", "lstm"):
            raise ValueError(f"cell must be 'gru' or 'lstm', got {cell!r}")
        rnn = nn.GRU if cell == "gru" else nn.LSTM
        self.rnn = rnn(n_features, hidden, num_layers=layers, batch_first=True)
        self.out_dim = hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-2]  # [..., N]
        flat = x.reshape(-1, x.shape[-2], x.shape[-1])  # [(...N), L, F]
        out, _ = self.rnn(flat)  # [(...N), L, H]
        return out[:, -1].reshape(*lead, -1)  # [..., N, H]


class LatentEncoder(nn.Module):
    """s(H, Y) -> (loc, scale) of the diagonal Gaussian over z.

    Per-point MLP (``hidden``: its widths, the last one the representation's), optional
    self-attention among the points, mean over valid points, then an MLP
    to (loc, scale) with ``scale = 0.1 + 0.9 sigmoid(.)`` (Kim et al. 2019). An empty set gives
    the representation 0 and hence the prior q(z | s_∅) = p(z) of the paper.
    """

    def __init__(
        self,
        in_dim: int,
        hidden=(128, 128),
        latent_dim: int = 64,
        self_attention: bool = False,
        n_heads: int = 8,
        residual: bool = True,
    ):
        super().__init__()
        width = hidden[-1]
        self.point = MLP(in_dim, tuple(hidden[:-1]), width)
        self.self_attn = (
            Attention("multihead", width, width, n_heads, residual=residual)
            if self_attention
            else None
        )
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.loc = nn.Linear(width, latent_dim)
        self.raw_scale = nn.Linear(width, latent_dim)
        self.latent_dim = latent_dim

    def forward(self, h, y, mask):
        """h [B, N, H], y [B, N, d], mask [B, N] -> loc, scale [B, 1, dz]."""
        r = self.point(torch.cat([h, y], -1))  # [B, N, D]
        if self.self_attn is not None:
            r = self.self_attn(r, r, r, mask)  # [B, N, D]
        s = self.head(masked_mean(r, mask))  # [B, D]
        loc = self.loc(s)[..., None, :]  # [B, 1, dz]
        scale = 0.1 + 0.9 * torch.sigmoid(self.raw_scale(s))[..., None, :]  # [B, 1, dz]
        return loc, scale


class DeterministicEncoder(nn.Module):
    """r*(H_C, Y_C, H_T): values from (h_c, y_c), keys/queries from h, cross-attention.

    ``attention='uniform'`` is the mean aggregation of a CNP / NP (the same r for every target).
    """

    def __init__(
        self,
        h_dim: int,
        y_dim: int,
        hidden=(128, 128),
        attention: str = "multihead",
        self_attention: bool = False,
        n_heads: int = 8,
        laplace_scale: float = 1.0,
        residual: bool = True,
    ):
        super().__init__()
        width = hidden[-1]
        self.values = MLP(h_dim + y_dim, tuple(hidden[:-1]), width)
        self.self_attn = (
            Attention("multihead", width, width, n_heads, residual=residual)
            if self_attention
            else None
        )
        self.keys = MLP(h_dim, (width,), width) if attention != "uniform" else None
        self.cross = Attention(attention, width, width, n_heads, laplace_scale, residual)
        self.out_dim = width

    def forward(self, hc, yc, ht, mask_c):
        """hc [B, Nc, H], yc [B, Nc, d], ht [B, Nt, H], mask_c [B, Nc] -> r* [B, Nt, D]."""
        v = self.values(torch.cat([hc, yc], -1))  # [B, Nc, D]
        if self.self_attn is not None:
            v = self.self_attn(v, v, v, mask_c)
        if self.keys is None:
            return self.cross(ht, hc, v, mask_c)  # [B, Nt, D]
        return self.cross(self.keys(ht), self.keys(hc), v, mask_c)  # [B, Nt, D]
