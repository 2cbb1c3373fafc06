"""Attention over a set of context points (Kim et al. 2019, Attentive Neural Processes).

Kinds: ``uniform`` (the mean of the values: the NP's aggregation), ``laplace``
(weights ``softmax(-|q - k|_1 / scale)``), ``dot`` (scaled dot product) and ``multihead``
(``n_heads`` dot-product heads with learned projections, the ANP default).

``multihead`` with ``residual=True`` (the default) is the transformer block of the reference ANP
code bases: ``u = LN(W_q q + MHA(q, k, v))``, ``out = LN(u + relu(W_o u))``. The residual
around the projected query keeps the target's own input in its representation and the layer
normalisations keep the scale of the values steady through a stack of such blocks; it is the
largest single gain on the 1-D GP benchmark (see the README's NP-core table). ``residual=False``
is the plain ``W_o MHA(q, k, v)`` of Vaswani et al. without the block around it.

All kinds take a key mask: masked context points get no weight (never a NaN from a softmax over
nothing); a task whose context is empty gets a zero attention read-out, so a plain block returns
zeros and a residual block returns its (normalised) query alone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Attention", "ATTENTION_KINDS"]

ATTENTION_KINDS = ("uniform", "laplace", "dot", "multihead")


def _masked_softmax(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    # logits [..., Nq, Nk], mask [..., 1, Nk] bool
    logits = logits.masked_fill(~mask, float("-inf"))
    w = torch.softmax(logits, dim=-1)
    return torch.nan_to_num(w, nan=0.0)  # rows with no valid key -> all zeros


def _dot_product_read(q, k, v, mask: torch.Tensor | None) -> torch.Tensor:
    """``softmax(q k^T / sqrt(d)) v`` over the valid keys, by torch's fused
    ``scaled_dot_product_attention``.

    q [..., Nq, d], k [..., Nk, d], v [..., Nk, dv], mask [..., Nk] bool (broadcasting over the
    leading dims) -> [..., Nq, dv]. A row with no valid key reads zeros and passes no gradient:
    torch (from 2.5) gives a fully masked row a zero softmax on every backend, which
    ``tests/test_nn.py`` checks on each one.
    """
    if mask is not None:  # [..., 1, Nk], given q's number of dims (the fused kernel needs them)
        mask = mask[..., None, :]
        mask = mask.view((1,) * (q.dim() - mask.dim()) + mask.shape)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


class Attention(nn.Module):
    def __init__(
        self,
        kind: str,
        dim_k: int,
        dim_v: int,
        n_heads: int = 8,
        scale: float = 1.0,
        residual: bool = True,
    ):
        super().__init__()
        if kind not in ATTENTION_KINDS:
            raise ValueError(f"attention kind must be one of {ATTENTION_KINDS}, got {kind!r}")
        self.kind = kind
        self.scale = scale
        if kind == "multihead":
            if dim_v % n_heads:
                raise ValueError(f"dim_v={dim_v} must be divisible by n_heads={n_heads}")
            self.n_heads = n_heads
            self.wq = nn.Linear(dim_k, dim_v, bias=False)
            self.wk = nn.Linear(dim_k, dim_v, bias=False)
            self.wv = nn.Linear(dim_v, dim_v, bias=False)
            self.wo = nn.Linear(dim_v, dim_v)
            self.residual = residual
            if residual:
                self.ln1 = nn.LayerNorm(dim_v)
                self.ln2 = nn.LayerNorm(dim_v)

    def forward(self, q, k, v, mask=None):
        """q [..., Nq, dk], k [..., Nk, dk], v [..., Nk, dv], mask [..., Nk] -> [..., Nq, dv]."""
        if self.kind in ("dot", "multihead"):
            return self._dot_forward(q, k, v, mask)
        if mask is None:
            mask = torch.ones(k.shape[:-1], dtype=torch.bool, device=k.device)
        m = mask[..., None, :]  # [..., 1, Nk]
        if self.kind == "uniform":
            w = m.to(v.dtype) / m.sum(-1, keepdim=True).clamp_min(1).to(v.dtype)  # [..., 1, Nk]
            out = w @ v  # [..., 1, dv]
            return out.expand(*out.shape[:-2], q.shape[-2], v.shape[-1])
        # laplace
        logits = -torch.cdist(q, k, p=1) / self.scale  # [..., Nq, Nk]
        return _masked_softmax(logits, m) @ v

    def _dot_forward(self, q, k, v, mask):
        if self.kind == "dot":
            return _dot_product_read(q, k, v, mask)  # scaled by 1/sqrt(dk)
        h = self.n_heads
        qp = self.wq(q)  # [..., Nq, dv]
        qh = qp.unflatten(-1, (h, -1)).transpose(-2, -3)  # [..., h, Nq, dv/h]
        kh = self.wk(k).unflatten(-1, (h, -1)).transpose(-2, -3)  # [..., h, Nk, dv/h]
        vh = self.wv(v).unflatten(-1, (h, -1)).transpose(-2, -3)  # [..., h, Nk, dv/h]
        mh = None if mask is None else mask[..., None, :]  # [..., 1, Nk]: every head alike
        out = _dot_product_read(qh, kh, vh, mh)  # [..., h, Nq, dv/h], scaled by 1/sqrt(dv/h)
        out = out.transpose(-2, -3).flatten(-2)  # [..., Nq, dv]
        if not self.residual:
            return self.wo(out)
        u = self.ln1(qp + out)  # [..., Nq, dv]
        return self.ln2(u + torch.relu(self.wo(u)))  # [..., Nq, dv]
