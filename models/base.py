"""The one interface of every registered model.

A model is a ``torch.nn.Module`` with

* ``encode(batch)``: the shared encoding of a batch (run once per step, given to both model and
  guide), or ``None``;
* ``model(batch, enc=None)`` and ``guide(batch, enc=None)``: a Pyro model/guide pair over the
  *normalised* batch. Every model ends in the same likelihood block, :meth:`emit`: sites
  ``y_loc`` and ``y_scale`` (deterministic, the Gaussian components) and ``y`` (the targets,
  masked where padded), so ``pyro.infer.Predictive`` gives samples *and* the predictive mixture
  of any model;
* a config dataclass whose fields are the constructor's keyword arguments.

Deterministic models (trained with MSE, or closed-form) get their predictive distribution by one
documented rule: a Gaussian around their prediction with a per-horizon, per-axis standard
deviation equal to the RMS of their residuals on validation tasks (``residual_scale``).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict, fields

import pyro
import pyro.distributions as dist
import torch
from torch import nn

__all__ = ["ForecastModel", "BetaNLLNormal", "config_from_dict"]


class BetaNLLNormal(dist.Normal):
    """A Normal whose ``log_prob`` is weighted by the detached variance to the power beta = 0.5
    (beta-NLL, Seitzer et al., ICLR 2022): a training loss under which a model can no longer
    lower its loss on hard points by widening its spread alone, while the gradient of the mean
    stays that of MSE scaled by sigma. Sampling is the Normal's; the predictive distribution
    and every metric are the plain Gaussian's. beta is a class constant so that ``expand``
    keeps it."""

    beta = 0.5

    def log_prob(self, value):
        return super().log_prob(value) * self.scale.detach().pow(2 * self.beta)


def config_from_dict(cls, d: dict):
    """Build a config dataclass from a dict (JSON lists become tuples; unknown keys refused)."""
    names = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config key(s) {unknown}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**kw)


class ForecastModel(nn.Module):
    name = "base"
    config_cls = None
    #: trained by SVI (False: fitted in closed form by ``fit_closed_form``)
    trainable = True
    #: has a latent variable (a non-empty guide)
    has_latent = False
    #: uses a fitted residual scale as its predictive spread
    residual_predictive = False
    #: the Normal of the likelihood block (BetaNLLNormal for the beta-NLL training loss)
    obs_dist = dist.Normal
    #: the registered model this one varies in one setting (None: a model of its own); the
    #: jobs' "every model" leaves variants out
    variant_of: str | None = None

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.normalizer = None  # arnp_pyro.data.Normalizer, set by fit
        self.residual_scale: torch.Tensor | None = None  # [Nt, d], normalised units
        # model and guide register the module's parameters with Pyro's param store, which
        # ``SVI`` with Pyro's optimisers needs; ``fit``'s own step (one ClippedAdam over the
        # module's parameters) reads them from the module and turns this off for its loop
        self.registers = True

    def register(self) -> None:
        """``pyro.module`` of this model, unless :attr:`registers` is off."""
        if self.registers:
            pyro.module(self.name, self)

    @contextmanager
    def unregistered(self):
        """Model and guide register nothing inside (a loop whose optimiser holds the module's
        parameters, such as ``fit``'s, needs no param store); restored on leaving."""
        before, self.registers = self.registers, False
        try:
            yield self
        finally:
            self.registers = before

    # -- interface -------------------------------------------------------------------------
    def encode(self, batch):
        return None

    def encode_for_prediction(self, batch):
        """What ``predict`` computes once and gives to every run of the model (default: the
        shared encoding of :meth:`encode`)."""
        return self.encode(batch)

    def model(self, batch, enc=None):  # pragma: no cover - abstract
        raise NotImplementedError

    def guide(self, batch, enc=None):
        """Empty guide (no latent variable)."""
        self.register()

    def prior_guide(self, batch, enc=None):
        """The guide of a forecast: z from the conditional prior q(z | s_C), never from the
        targets (empty without a latent variable). ``Predictive(m.model, guide=m.prior_guide)``
        and the ``"ml"`` objective use it."""
        self.register()

    def fit_closed_form(self, tasks, normalizer) -> None:  # pragma: no cover - closed form only
        raise NotImplementedError

    def fit_mean_function(self, tasks, normalizer) -> None:
        """Fit the closed-form part of a trained model's mean function on its training tasks,
        before the first step (``fit`` calls it; a fine-tuning fits it again on its own data).
        Nothing to fit by default."""

    def config_dict(self) -> dict:
        return asdict(self.config)

    # -- helpers ---------------------------------------------------------------------------
    def check_batch(self, batch) -> None:
        F = getattr(self.config, "n_features", None)
        if F is not None and batch.xc.shape[-1] != F:
            raise ValueError(
                f"{self.name}: batch has {batch.xc.shape[-1]} features per frame, the model was "
                f"built for {F}"
            )
        d = getattr(self.config, "y_dim", 2)
        if batch.yc.shape[-1] != d:
            raise ValueError(f"{self.name}: batch y has {batch.yc.shape[-1]} dims, expected {d}")
        batch.check_finite()

    @staticmethod
    def context_velocity_extrapolation(batch, window_s: float = 0.5) -> torch.Tensor:
        """The ego offsets a constant velocity would give, from the context alone, [B, Nt, d].

        The velocity is the least-squares slope of the last ``window_s`` of valid context
        offsets (0 for an empty context); units are those of ``batch.yc`` per second.
        """
        dt = float(batch.lead[0, 0]) if batch.lead.numel() and batch.lead[0, 0] > 0 else 0.1
        k = max(2, int(round(window_s / dt)) + 1)
        yc = batch.yc  # [B, Nc, d]
        # rank of each valid context point counted from the newest (1 = t0); padding anywhere
        rank = batch.mask_c.flip(1).cumsum(1).flip(1)  # [B, Nc]
        w = (batch.mask_c & (rank <= k)).to(yc.dtype)[..., None]  # [B, Nc, 1]
        tau = (-(rank - 1).to(yc.dtype) * dt)[..., None]  # [B, Nc, 1] seconds before t0
        n = w.sum(1).clamp_min(1e-9)  # [B, 1]
        tm = (w * tau).sum(1) / n  # [B, 1]
        ym = (w * yc).sum(1) / n  # [B, d]
        cov = (w * (tau - tm[:, None]) * (yc - ym[:, None])).sum(1)  # [B, d]
        var = (w * (tau - tm[:, None]) ** 2).sum(1)  # [B, 1]
        v = torch.where(var > 1e-12, cov / var.clamp_min(1e-12), torch.zeros_like(cov))
        return v[:, None, :] * batch.lead[..., None].to(yc.dtype)  # [B, Nt, d]

    def predictive_scale(self, loc: torch.Tensor) -> torch.Tensor:
        """The residual rule's scale, broadcast to loc [..., B, Nt, d]."""
        if self.residual_scale is None:
            return torch.ones_like(loc)
        s = self.residual_scale.to(device=loc.device, dtype=loc.dtype)  # [Nt, d]
        Nt = loc.shape[-2]
        if s.shape[0] < Nt:  # padded targets past the fitted horizon get its last spread
            s = torch.cat([s, s[-1:].expand(Nt - s.shape[0], -1)])
        return s[:Nt].expand_as(loc)

    def emit(self, batch, loc: torch.Tensor, scale: torch.Tensor) -> None:
        """The likelihood block shared by every model (inside the ``tasks`` plate).

        loc, scale [..., B, Nt, d]; y [B, Nt, d] observed (training) or sampled (``yt=None``).
        """
        Nt = batch.mask_t.shape[-1]
        with pyro.plate("targets", Nt, dim=-1):
            pyro.deterministic("y_loc", loc, event_dim=1)
            pyro.deterministic("y_scale", scale, event_dim=1)
            pyro.sample("y", self.obs_dist(loc, scale).to_event(1).mask(batch.mask_t), obs=batch.yt)

    def emit_labelled_modes(self, batch, logits, loc, scale) -> None:
        """The likelihood block of trajectory modes whose mode is observed (inside the ``tasks``
        plate): ``p(k | C) p(y_T | mode k, C)``, ``k = batch.manoeuvre`` [B].

        logits [..., B, K]; loc, scale [..., B, Nt, K, d]."""
        if batch.yt is None:
            raise ValueError(f"{self.name}: observed modes need the targets (batch.yt)")
        k = batch.manoeuvre.to(logits.device)  # [B]
        pyro.sample("manoeuvre", dist.Categorical(logits=logits[..., None, :]), obs=k[:, None])
        Nt, K, d = loc.shape[-3:]
        idx = k.view(-1, 1, 1, 1).expand(*loc.shape[:-2], 1, d)  # [..., B, Nt, 1, d]
        pick = [t.gather(-2, idx).squeeze(-2) for t in (loc, scale)]  # [..., B, Nt, d]
        self.emit(batch, *pick)

    def emit_modes(self, batch, logits, loc, scale) -> None:
        """The likelihood block of a mixture of K modes (inside the ``tasks`` plate, dim -2).

        loc, scale [..., B, Nt, K, d]; logits [..., B, Nt, K] (weights per target point:
        ``p(y_t) = sum_k pi_tk N(y_t | mu_tk, sigma_tk)`` for each point) or [..., B, K] (one
        mode per task: ``p(y_T) = sum_k pi_k prod_t N(y_t | mu_tk, sigma_tk)``).

        With targets (training, scoring) the mode is summed out exactly, so ``Trace_ELBO``
        needs no guide for it and no score-function gradient. Without (``yt=None``,
        ``Predictive``) the mode is drawn and its Gaussians go through :meth:`emit`, so the S
        samples give the equal-weight mixture every metric reads, a Monte Carlo estimate of the
        K-mode one. Per point, one uniform per task (site ``mode_u``) picks the mode of every
        point by the inverse CDF of its weights: each point's marginal is exact and a sample's
        mode changes along the horizon only where the weights do, so trajectories stay whole.
        """
        Nt, K, d = loc.shape[-3:]
        per_point = logits.dim() == loc.dim() - 1
        if batch.yt is None:
            if per_point:
                u = pyro.sample(  # [..., B, 1]
                    "mode_u",
                    dist.Uniform(loc.new_zeros(loc.shape[-4], 1), 1.0),
                    infer={"mode_draw": True},
                )
                cdf = torch.softmax(logits, -1).cumsum(-1)  # [..., B, Nt, K]
                k = (cdf < u[..., None]).sum(-1).clamp_max(K - 1)  # [..., B, Nt]
            else:
                k = pyro.sample(
                    "mode", dist.Categorical(logits=logits[..., None, :])
                )  # [..., B, 1]
            shape = torch.broadcast_shapes(k.shape, loc.shape[:-2])  # [..., B, Nt]
            idx = k.expand(shape)[..., None, None].expand(*shape, 1, d)  # [..., B, Nt, 1, d]
            pick = [t.expand(*shape, K, d).gather(-2, idx).squeeze(-2) for t in (loc, scale)]
            self.emit(batch, *pick)  # [..., B, Nt, d] each
            return
        if per_point:
            with pyro.plate("targets", Nt, dim=-1):
                comp = dist.Normal(loc, scale).to_event(1)  # batch [..., B, Nt, K], event [d]
                mix = dist.MixtureSameFamily(dist.Categorical(logits=logits), comp)
                pyro.sample("y", mix.mask(batch.mask_t), obs=batch.yt)
            return
        m = batch.mask_t[:, None, None, :, None]  # [B, 1, 1, Nt, 1]
        comp = (
            dist.Normal(
                loc.transpose(-3, -2)[..., None, :, :, :],
                scale.transpose(-3, -2)[..., None, :, :, :],
            )
            .mask(m)
            .to_event(2)
        )  # batch [..., B, 1, K], event [Nt, d]
        mix = dist.MixtureSameFamily(dist.Categorical(logits=logits[..., None, :]), comp)
        pyro.sample("y", mix, obs=batch.yt[:, None])  # [B, 1, Nt, d]
