"""Encoders: the recurrent window encoder Φ (eq. 1), the latent path s(H, Y) and the
deterministic attentive path r*(H_C, Y_C, H_T) (eq. 2)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .attention import Attention
from .mlp import MLP

__all__ = [
    "WindowEncoder",
    "sliding_frames",
    "LatentEncoder",
    "DeterministicEncoder",
    "masked_mean",
]


def masked_mean(r: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of r [..., N, D] over valid points mask [..., N]; zeros for an empty set."""
    w = mask.to(r.dtype)[..., None]  # [..., N, 1]
    return (r * w).sum(-2) / w.sum(-2).clamp_min(1.0)  # [..., D]


def sliding_frames(x: torch.Tensor) -> torch.Tensor | None:
    """The frames ``[B, N+L-1, F]`` of windows ``x [B, N, L, F]`` that slide on one frame a
    point (window n+1 is window n moved on by one frame, as a task's consecutive points are),
    else None. Exact: the windows are read back from the frames entry for entry."""
    N, L = x.shape[-3], x.shape[-2]
    if N < 2 or L < 2 or not torch.equal(x[:, 1:, :-1], x[:, :-1, 1:]):
        return None
    return torch.cat([x[:, 0], x[:, 1:, -1]], dim=1)  # [B, N+L-1, F]


class WindowEncoder(nn.Module):
    """Φ of eq. 1: a GRU or LSTM over each L-frame window, all windows in one batched call.

    Input ``x [..., N, L, F]`` (absent entries are 0 with a 0 presence flag), output
    ``h [..., N, H]``: the last hidden state of each window.

    A task's windows overlap: its consecutive points' windows share L-1 frames. On the CPU,
    with one layer and windows that slide (:func:`sliding_frames`), the input projection
    ``W_ih x + b_ih`` is computed once per frame, not once per window and frame (N+L-1 rows for
    N*L), and the recurrence runs on those rows. It is torch's own CPU cell, operation for
    operation (the same parameters, the same values). Anything else goes through ``nn.GRU`` /
    ``nn.LSTM``, as does everything when ``share_frames`` is set False (the benchmark's
    comparison).
    """

    def __init__(self, n_features: int, hidden: int = 64, cell: str = "gru", layers: int = 1):
        super().__init__()
        if cell not in ("gru", "lstm"):
            raise ValueError(f"cell must be 'gru' or 'lstm', got {cell!r}")
        rnn = nn.GRU if cell == "gru" else nn.LSTM
        self.rnn = rnn(n_features, hidden, num_layers=layers, batch_first=True)
        self.out_dim = hidden
        self.share_frames = True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-2]  # [..., N]
        x4 = x.reshape(-1, *x.shape[-3:])  # [B, N, L, F]
        frames = None
        # on the CPU, where it was measured (docs/log/performance.md); elsewhere the module's own
        # kernel (cuDNN's fused recurrence on CUDA) until the shared path is timed there
        if (self.share_frames and x.device.type == "cpu" and self.rnn.num_layers == 1
                and not x.requires_grad):  # fmt: skip
            frames = sliding_frames(x4)  # [B, N+L-1, F]
        if frames is not None:
            return self._shared(frames, x4.shape[1], x4.shape[2]).reshape(*lead, -1)
        flat = x.reshape(-1, x.shape[-2], x.shape[-1])  # [(...N), L, F]
        out, _ = self.rnn(flat)  # [(...N), L, H]
        return out[:, -1].reshape(*lead, -1)  # [..., N, H]

    def _shared(self, frames: torch.Tensor, N: int, L: int) -> torch.Tensor:
        """The last hidden state [B, N, H] of the N windows of L frames sliding over
        ``frames [B, N+L-1, F]``; window n's step l reads frame n + l."""
        r = self.rnn
        g_in = F.linear(frames, r.weight_ih_l0, r.bias_ih_l0)  # [B, N+L-1, G*H]
        h = c = None  # zeros, the initial state of every window
        for step in range(L):
            gi = g_in[:, step : step + N]  # [B, N, G*H]: frame n + step of window n
            gh = r.bias_hh_l0 if h is None else F.linear(h, r.weight_hh_l0, r.bias_hh_l0)
            if isinstance(r, nn.GRU):  # gates r, z, n (torch's order)
                i_r, i_z, i_n = gi.chunk(3, -1)
                h_r, h_z, h_n = gh.chunk(3, -1)
                reset = torch.sigmoid(h_r + i_r)
                update = torch.sigmoid(h_z + i_z)
                new = torch.tanh(i_n + h_n * reset)
                h = new - new * update if h is None else (h - new) * update + new
            else:  # gates i, f, g, o
                i, f, g, o = (gh + gi).chunk(4, -1)
                i, f, g, o = torch.sigmoid(i), torch.sigmoid(f), torch.tanh(g), torch.sigmoid(o)
                c = i * g if c is None else f * c + i * g
                h = o * torch.tanh(c)
        return h  # [B, N, H]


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
