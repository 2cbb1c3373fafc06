"""Shared part of the physics baselines: polynomial extrapolation of the ego's own motion."""

from __future__ import annotations

import pyro
import torch

from .base import ForecastModel

__all__ = ["ExtrapolationModel"]


class ExtrapolationModel(ForecastModel):
    """Extrapolates the ego offset; spread by the residual rule (fitted by ``fit``)."""

    trainable = False
    residual_predictive = True
    order = 1

    def __init__(self, config):
        super().__init__(config)
        self.register_buffer("_anchor", torch.zeros(1))  # carries the device

    def fit_closed_form(self, tasks, normalizer) -> None:  # nothing to fit but the residuals
        return None

    def extrapolate(self, batch) -> torch.Tensor:
        """loc [B, Nt, d] in normalised units."""
        lead = batch.lead[..., None]  # [B, Nt, 1] s
        s = self.normalizer.y_scale_t(batch.yc) if self.normalizer is not None else 1.0
        if self.order == 1 and self.config.velocity == "state" and batch.ego_state_t0 is not None:
            v = batch.ego_state_t0[:, None, 2:4] / s  # [B, 1, d] normalised units per second
            return v * lead
        # least-squares polynomial over the last fit_window_s of context offsets
        dt = float(batch.lead[0, 0]) if batch.lead.numel() else 0.1
        k = max(self.order + 1, int(round(self.config.fit_window_s / dt)) + 1)
        yc = batch.yc[:, -k:].double()  # [B, k, d] (float64: a well-conditioned solve)
        m = batch.mask_c[:, -k:].to(yc.dtype)  # [B, k]
        tau = (torch.arange(k, dtype=yc.dtype, device=yc.device) - (k - 1)) * dt  # [k] <= 0
        V = torch.stack([tau**p for p in range(self.order + 1)], -1)  # [k, p]
        W = V[None] * m[..., None]  # [B, k, p]
        A = W.transpose(1, 2) @ V[None].expand_as(W)  # [B, p, p]
        A = A + 1e-6 * torch.eye(self.order + 1, dtype=yc.dtype, device=yc.device)
        coef = torch.linalg.solve(A, W.transpose(1, 2) @ yc)  # [B, p, d]
        tl = batch.lead.double()  # [B, Nt]
        Vt = torch.stack([tl**p for p in range(self.order + 1)], -1)  # [B, Nt, p]
        return (Vt @ coef).to(batch.yc.dtype)  # [B, Nt, d]

    def model(self, batch, enc=None):
        self.register()
        self.check_batch(batch)
        loc = self.extrapolate(batch)
        with pyro.plate("tasks", loc.shape[0], dim=-2):
            self.emit(batch, loc, self.predictive_scale(loc))
