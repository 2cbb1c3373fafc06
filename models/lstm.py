"""LSTM: an encoder-decoder over the ego history and the neighbour states, trained with MSE.

The encoder LSTM reads the context frames (each frame's features and the ego offset y_c); the
decoder LSTM, started from the encoder's state, reads the target frames' features (neighbour
states; in the ``causal`` protocol these are masked after t0) and emits the ego offset of each
target frame. Dropout is a latent Bernoulli mask on the decoder's hidden states, sampled in the
model *and* the guide from the same distribution (so it adds nothing to the ELBO): training is
plain dropout, and ``Predictive`` draws a new mask per sample: MC dropout (Gal & Ghahramani 2016).
The spread of each component is the residual rule of :mod:`arnp_pyro.models.base`.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyro
import pyro.distributions as dist
import torch
from torch import nn

from arnp_pyro.data.tasks import N_FEATURES
from arnp_pyro.nn import MLP

from .base import ForecastModel

__all__ = ["LSTMConfig", "LSTMForecaster"]


@dataclass
class LSTMConfig:
    n_features: int = N_FEATURES
    y_dim: int = 2
    hidden: int = 64
    layers: int = 1
    head_hidden: tuple = (64,)
    dropout: float = 0.1  # MC dropout rate on the decoder states (0 disables it)
    mean_function: str = "cv"  # as in the NP family: "cv" (deviation from CV) or "zero"

    def __post_init__(self):
        self.head_hidden = tuple(self.head_hidden)
        if self.mean_function not in ("zero", "cv"):
            raise ValueError(f"mean_function must be 'zero' or 'cv', got {self.mean_function!r}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


class LSTMForecaster(ForecastModel):
    name = "lstm"
    config_cls = LSTMConfig
    residual_predictive = True

    def __init__(self, config: LSTMConfig | None = None, **kwargs):
        super().__init__(config or LSTMConfig(**kwargs))
        c = self.config
        self.encoder = nn.LSTM(c.n_features + c.y_dim, c.hidden, c.layers, batch_first=True)
        self.decoder = nn.LSTM(c.n_features, c.hidden, c.layers, batch_first=True)
        self.head = MLP(c.hidden, c.head_hidden, c.y_dim)

    def encode(self, batch):
        self.check_batch(batch)
        xc = batch.xc[..., -1, :] * batch.mask_c[..., None]  # [B, Nc, F] current frames
        yc = batch.yc * batch.mask_c[..., None]  # [B, Nc, d]
        _, state = self.encoder(torch.cat([xc, yc], -1))
        hs, _ = self.decoder(batch.xt[..., -1, :], state)  # [B, Nt, H]
        return hs

    def _dropout_mask(self, B, device):
        c = self.config
        if c.dropout <= 0:
            return None
        keep = torch.full((B, 1, c.hidden), 1 - c.dropout, device=device)
        return pyro.sample("dropout", dist.Bernoulli(keep).to_event(1))  # [..., B, 1, H]

    def model(self, batch, enc=None):
        self.register()
        hs = self.encode(batch) if enc is None else enc  # [B, Nt, H]
        with pyro.plate("tasks", hs.shape[0], dim=-2):
            mask = self._dropout_mask(hs.shape[0], hs.device)
            if mask is not None:
                hs = hs * mask / (1 - self.config.dropout)  # [..., B, Nt, H]
            loc = self.head(hs)  # [..., B, Nt, d]
            if self.config.mean_function == "cv":
                loc = loc + self.context_velocity_extrapolation(batch)
            self.emit(batch, loc, self.predictive_scale(loc))

    def guide(self, batch, enc=None):
        self.register()
        with pyro.plate("tasks", batch.xc.shape[0], dim=-2):
            self._dropout_mask(batch.xc.shape[0], batch.xc.device)  # same Bernoulli: zero KL
