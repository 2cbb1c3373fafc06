"""The neural-process family as one Pyro model/guide pair, configured by its parts.

ARNP, ANP, NP and RMIN differ only in which parts they use:

=====  ================  ==============  ========================  ==================
model  window encoder Φ  latent path z   deterministic path        likelihood
=====  ================  ==============  ========================  ==================
ARNP   GRU/LSTM (eq. 1)  yes (eq. 2-5)   cross-attention r*        Gaussian
ANP    none (frame t)    yes             cross-attention r*        Gaussian
NP     none (frame t)    yes             none                      Gaussian
RMIN   GRU/LSTM          none            mean aggregation (CNP)    MSE or Gaussian
=====  ================  ==============  ========================  ==================

Every one of them can have a mixture decoder instead (``n_modes`` K > 1, :meth:`_decode_modes`,
likelihood block ``ForecastModel.emit_modes``): K Gaussians per target point with weights per
point (``mode_weights="point"``) or one per task (``"trajectory"``), the mode summed out in the
likelihood and drawn by ``Predictive``.

Generative model (eq. 2): ``z ~ q(z | s_C)``, ``y_T ~ N(mu, sigma)(h_T, r*(H_C, Y_C, H_T), z)``;
guide (eq. 3-5): ``z ~ q(z | s_T)`` with ``s_T = s(H_C ∪ H_T, Y_C ∪ Y_T)``. ``Trace_ELBO`` on
this pair is eq. 5: ``E_q(z|s_T)[log p(Y_T | z, H_T, r*)] - KL(q(z|s_T) || q(z|s_C))``, the KL
estimated by Monte Carlo (``TraceMeanField_ELBO`` computes it in closed form). ``fit`` trains
by default on the predictive objective instead (``TracePredictive`` over ``prior_guide``, the
conditional prior; ``inference/svi.py``); eq. 5 is ``FitConfig(objective="trace")``.

Mean function: by default (``mean_function='cv'``) the decoder's mean is added to the
constant-velocity extrapolation of the context points (the least-squares velocity of the last
0.5 s of y_C), so the networks learn the deviation from constant velocity. This is the one
departure from the paper's equations (``mean_function='zero'`` restores them); every learned
model (NP family, LSTM, RKHS) uses the same mean function, so comparisons stay like with like.
``mean_function='linear'`` (registered as ``arnp-blr``) adds the decoder's output to the linear
floor's mean instead (:mod:`arnp_pyro.models.blr`, fitted in closed form on the training tasks
by ``fit_mean_function`` before the first step): the networks learn what the floor misses.
Measured on 168 simulated training scenarios, 1500 steps, paper protocol: NLL 0.42 with it
against 2.07 without, longitudinal RMSE at 4 s 1.7 m against 2.3 m, lateral RMSE at 4 s about
the same (0.76 m against 0.73 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine

from arnp_pyro.data.tasks import N_FEATURES
from arnp_pyro.nn import (
    DeterministicEncoder,
    GaussianDecoder,
    LatentEncoder,
    MixtureGaussianDecoder,
    WindowEncoder,
)

from .base import BetaNLLNormal, ForecastModel
from .blr import BayesianLinearRegression, BLRConfig

__all__ = ["NPFamilyConfig", "NeuralProcessFamily"]


@dataclass
class NPFamilyConfig:
    n_features: int = N_FEATURES
    y_dim: int = 2
    recurrent: bool = True
    rnn_cell: str = "gru"
    rnn_hidden: int = 64
    rnn_layers: int = 1
    latent: bool = True
    latent_dim: int = 64
    latent_self_attention: bool = False
    deterministic: str | None = "multihead"  # None, "uniform", "laplace", "dot", "multihead"
    det_self_attention: bool = False
    hidden: tuple = (128, 128)
    decoder_hidden: tuple = (128, 128)
    n_heads: int = 8
    # residual connections and layer normalisation around every multi-head attention (the
    # reference ANP's block); False gives the plain W_o MHA(q, k, v)
    attention_residual: bool = True
    min_scale: float = 0.01
    # or "mse" (unit-variance Normal: the loss is MSE / 2) or "beta-nll" (the Gaussian NLL
    # weighted by the detached variance^0.5, models.base.BetaNLLNormal)
    likelihood: str = "gaussian"
    # "cv": the decoder gives the deviation from the constant-velocity extrapolation of the
    # context (a fixed mean function, shared by every learned model); "zero": the decoder gives
    # y itself, as written in the paper; "linear": the deviation from the linear floor's mean
    # (models.blr, fitted in closed form on the training tasks before the first step;
    # trajectory tasks only)
    mean_function: str = "cv"
    # K > 1: the decoder gives a mixture of K modes (a Gaussian per target point for each),
    # whose spread can differ between "keeps the lane" and "is changing"; 1 is the paper's
    # single Gaussian. mode_weights: "point", the weights of each target point (the
    # likelihood is the per-point mixture: a composite likelihood whose marginals are the
    # ones every metric scores), or "trajectory", one weight per task for the whole target
    # set (the likelihood of the joint trajectory, the points independent within a mode)
    n_modes: int = 1
    mode_weights: str = "point"
    # True (with n_modes=3, mode_weights="trajectory"): the three modes are the manoeuvres over
    # the horizon (left, keep, right: Batch.manoeuvre), trained with the labels of the training
    # data: the likelihood is p(manoeuvre | C) p(y_T | manoeuvre, C), so the modes' weights
    # are the predicted probabilities of each manoeuvre, known at t0. A forecast (no targets)
    # draws the manoeuvre from them, as any trajectory mixture does
    manoeuvre_modes: bool = False

    def __post_init__(self):
        self.hidden = tuple(self.hidden)
        self.decoder_hidden = tuple(self.decoder_hidden)
        if not self.latent and self.deterministic is None:
            raise ValueError("a neural process needs a latent path, a deterministic path or both")
        if self.mean_function not in ("zero", "cv", "linear"):
            raise ValueError(
                f"mean_function must be 'zero', 'cv' or 'linear', got {self.mean_function!r}"
            )
        if self.mean_function == "linear" and self.n_features != N_FEATURES:
            raise ValueError(
                f"mean_function='linear' needs trajectory tasks ({N_FEATURES} features), got "
                f"n_features={self.n_features}"
            )
        if self.likelihood not in ("gaussian", "mse", "beta-nll"):
            raise ValueError(
                f"likelihood must be 'gaussian', 'mse' or 'beta-nll', got {self.likelihood!r}"
            )
        if not isinstance(self.n_modes, int) or isinstance(self.n_modes, bool) or self.n_modes < 1:
            raise ValueError(f"n_modes must be an integer >= 1, got {self.n_modes!r}")
        if self.mode_weights not in ("point", "trajectory"):
            raise ValueError(
                f"mode_weights must be 'point' or 'trajectory', got {self.mode_weights!r}"
            )
        if self.manoeuvre_modes and (self.n_modes != 3 or self.mode_weights != "trajectory"):
            raise ValueError(
                "manoeuvre_modes needs n_modes=3 and mode_weights='trajectory' (a mode for each "
                f"of left, keep, right), got n_modes={self.n_modes}, "
                f"mode_weights={self.mode_weights!r}"
            )
        if self.n_modes > 1 and self.likelihood != "gaussian":
            raise ValueError(
                f"n_modes={self.n_modes} needs likelihood='gaussian' (a mixture of fixed-variance "
                f"or beta-weighted Gaussians is not a likelihood), got {self.likelihood!r}"
            )


class NeuralProcessFamily(ForecastModel):
    name = "np_family"
    config_cls = NPFamilyConfig

    def __init__(self, config: NPFamilyConfig | None = None, **kwargs):
        config = config or self.config_cls(**kwargs)
        super().__init__(config)
        c = config
        self.has_latent = c.latent
        self.residual_predictive = c.likelihood == "mse"
        if c.likelihood == "beta-nll":
            self.obs_dist = BetaNLLNormal
        if c.recurrent:
            self.phi = WindowEncoder(c.n_features, c.rnn_hidden, c.rnn_cell, c.rnn_layers)
            h_dim = c.rnn_hidden
        else:
            self.phi = None
            h_dim = c.n_features
        self.latent_encoder = (
            LatentEncoder(
                h_dim + c.y_dim,
                c.hidden,
                c.latent_dim,
                c.latent_self_attention,
                c.n_heads,
                residual=c.attention_residual,
            )
            if c.latent
            else None
        )
        self.det_encoder = (
            DeterministicEncoder(
                h_dim,
                c.y_dim,
                c.hidden,
                c.deterministic,
                c.det_self_attention,
                c.n_heads,
                residual=c.attention_residual,
            )
            if c.deterministic
            else None
        )
        dec_in = (
            h_dim + (c.hidden[-1] if c.deterministic else 0) + (c.latent_dim if c.latent else 0)
        )
        self.decoder = (
            GaussianDecoder(dec_in, c.y_dim, c.decoder_hidden, c.min_scale)
            if c.n_modes == 1
            else MixtureGaussianDecoder(
                dec_in,
                c.y_dim,
                c.n_modes,
                c.decoder_hidden,
                c.min_scale,
                per_point=c.mode_weights == "point",
            )
        )
        # mean_function="linear": the BLR floor whose mean the decoder's output is added to
        self.linear_mean = (
            BayesianLinearRegression(BLRConfig(y_dim=c.y_dim))
            if c.mean_function == "linear"
            else None
        )
        self.kl_beta = 1.0  # KL annealing weight, set by fit

    # -- the mean function ---------------------------------------------------------------------
    def fit_mean_function(self, tasks, normalizer) -> None:
        """``mean_function="linear"``: the BLR floor fitted on ``tasks`` (its own closed form)."""
        if self.linear_mean is not None:
            self.linear_mean.fit_closed_form(tasks, normalizer)

    def closed_form_state(self):
        return None if self.linear_mean is None else self.linear_mean.closed_form_state()

    def load_closed_form_state(self, state):
        self.linear_mean.load_closed_form_state(state)

    def mean(self, batch) -> torch.Tensor | None:
        """The mean function at the targets, [B, Nt, d], or None (``"zero"``): the CV
        extrapolation of the context, or the linear floor's mean (the CV extrapolation until
        it is fitted: the floor with zero weights)."""
        f = self.config.mean_function
        if f == "zero":
            return None
        if f == "linear" and self.linear_mean.state is not None:
            return self.linear_mean.predict_loc_scale(batch)[0]
        return self.context_velocity_extrapolation(batch)

    # Φ (eq. 1), once per step, shared by model and guide
    def encode(self, batch):
        self.check_batch(batch)
        if self.phi is None:  # NP / ANP: the current frame's features
            return batch.xc[..., -1, :], batch.xt[..., -1, :]  # [B, Nc, F], [B, Nt, F]
        B, Nc = batch.xc.shape[:2]
        h = self.phi(torch.cat([batch.xc, batch.xt], dim=1))  # [B, Nc+Nt, H]
        return h[:, :Nc], h[:, Nc:]  # [B, Nc, H], [B, Nt, H]

    def encode_for_prediction(self, batch):
        """:meth:`encode` and what of the model does not depend on z: the deterministic path
        r* and the conditional prior's parameters, computed once for the runs of the model that
        ``Predictive`` makes (two unvectorised, one over the S samples), not once per run."""
        hc, ht = self.encode(batch)
        r = self.det_encoder(hc, batch.yc, ht, batch.mask_c) if self.det_encoder else None
        prior = self.latent_encoder(hc, batch.yc, batch.mask_c) if self.latent_encoder else None
        return hc, ht, r, prior  # [B, Nc, H], [B, Nt, H], [B, Nt, D] | None, ([B, 1, dz],) * 2

    @staticmethod
    def _unpack(enc):
        """(hc, ht, r*, prior) of an :meth:`encode` or :meth:`encode_for_prediction` result."""
        return (*enc, None, None) if len(enc) == 2 else tuple(enc)

    def _decoder_inputs(self, batch, hc, ht, z, r=None):
        parts = [ht]  # [B, Nt, H]
        if self.det_encoder is not None:
            if r is None:
                r = self.det_encoder(hc, batch.yc, ht, batch.mask_c)  # r* [B, Nt, D]
            parts.append(r)
        if z is not None:
            parts.append(z)  # [..., B, 1, dz]
        return parts

    def _decode_modes(self, batch, hc, ht, z, r=None):
        """The K modes (``n_modes > 1``): logits [..., B, K] (per point: [..., B, Nt, K]), loc
        and scale [..., B, Nt, K, d]; the mean function is added to every mode."""
        parts = self._decoder_inputs(batch, hc, ht, z, r)
        logits, loc, scale = self.decoder(*parts, mask=batch.mask_t)
        m = self.mean(batch)
        if m is not None:
            loc = loc + m[..., None, :]  # [B, Nt, 1, d]
        return logits, loc, scale

    def decode(self, batch, hc, ht, z, r=None):
        """The decoder's p(y_T | h_T, r*_C, z) of a one-mode model: loc and scale [..., B, Nt,
        d] (the mean function added; the fixed scale of an ``mse`` likelihood). ``r`` is the
        deterministic path's r*_C where it is known already (computed from ``hc`` if not)."""
        if self.config.n_modes > 1:
            raise ValueError(f"{self.name}: n_modes > 1 decodes with _decode_modes")
        loc, scale = self.decoder(*self._decoder_inputs(batch, hc, ht, z, r))  # [..., B, Nt, d]
        m = self.mean(batch)
        if m is not None:
            loc = loc + m  # [B, Nt, d] broadcast
        if self.config.likelihood == "mse":
            scale = self.predictive_scale(loc)
        return loc, scale

    def model(self, batch, enc=None):
        if enc is None or len(enc) == 2 or torch.is_grad_enabled():
            # registers the parameters for SVI; a prediction's runs (``enc`` from
            # :meth:`encode_for_prediction`, under no_grad) optimise nothing and read them from
            # the module, and registering 37 parameters was a quarter of a prediction's time
            self.register()
        hc, ht, r, prior = self._unpack(self.encode(batch) if enc is None else enc)
        B = hc.shape[0]
        with pyro.plate("tasks", B, dim=-2):
            z = None
            if self.latent_encoder is not None:
                # eq. 2: the conditional prior q(z | s_C); s_∅ gives p(z) for an empty context
                loc, scale = prior or self.latent_encoder(hc, batch.yc, batch.mask_c)  # [B, 1, dz]
                with poutine.scale(scale=self.kl_beta):  # KL annealing only
                    z = pyro.sample("z", dist.Normal(loc, scale).to_event(1))  # [..., B, 1, dz]
            # decoder p(y_T | h_T, r*_C, z)
            if self.config.n_modes > 1:  # a mixture of K modes
                modes = self._decode_modes(batch, hc, ht, z, r)
                if self.config.manoeuvre_modes and batch.manoeuvre is not None:
                    self.emit_labelled_modes(batch, *modes)  # the manoeuvre observed
                else:
                    self.emit_modes(batch, *modes)
            else:
                self.emit(batch, *self.decode(batch, hc, ht, z, r))

    def posterior(self, batch, hc, ht):
        """loc, scale [B, 1, dz] of q(z | s_T), from context and targets together (eq. 3-5):
        the targets alone where they already hold the context, so every point counts once."""
        if batch.targets_hold_context:
            return self.latent_encoder(ht, batch.yt, batch.mask_t)  # [B, 1, dz]
        h_all = torch.cat([hc, ht], 1)  # [B, Nc+Nt, H]
        y_all = torch.cat([batch.yc, batch.yt], 1)  # [B, Nc+Nt, d]
        m_all = torch.cat([batch.mask_c, batch.mask_t], 1)  # [B, Nc+Nt]
        return self.latent_encoder(h_all, y_all, m_all)

    def guide(self, batch, enc=None):
        self.register()
        if self.latent_encoder is None:
            return
        if batch.yt is None:
            raise ValueError(f"{self.name}: the guide q(z | s_T) needs the targets (batch.yt)")
        hc, ht = self._unpack(self.encode(batch) if enc is None else enc)[:2]
        B = hc.shape[0]
        with pyro.plate("tasks", B, dim=-2):
            loc, scale = self.posterior(batch, hc, ht)  # eq. 3-5: q(z | s_T), [B, 1, dz]
            with poutine.scale(scale=self.kl_beta):
                pyro.sample("z", dist.Normal(loc, scale).to_event(1))

    def prior_guide(self, batch, enc=None):
        self.register()
        if self.latent_encoder is None:
            return
        hc, _, _, prior = self._unpack(self.encode(batch) if enc is None else enc)
        with pyro.plate("tasks", hc.shape[0], dim=-2):
            # eq. 2 as the guide: q(z | s_C), the distribution a forecast draws z from, so that
            # p(z | s_C) / q(z | s_C) = 1 and the importance weights are the likelihoods alone
            loc, scale = prior or self.latent_encoder(hc, batch.yc, batch.mask_c)  # [B, 1, dz]
            with poutine.scale(scale=self.kl_beta):
                pyro.sample("z", dist.Normal(loc, scale).to_event(1))
