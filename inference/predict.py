"""Predictions by ``pyro.infer.Predictive`` and per-point predictive log-likelihoods.

Every model's Pyro model ends in the sites ``y_loc``, ``y_scale`` (the Gaussian components) and
``y``. With the targets removed (``yt=None``, or Predictive would return the observations),
``Predictive`` draws S samples of the latent path (z ~ q(z | s_C)) and of y; the predictive
distribution is the equally weighted mixture of the S Gaussians (a K-mode model draws its mode
too, so the S samples also estimate its mixture over modes). ``latent_at_mean=True`` fixes
every latent site at the mean of its distribution instead (the "z at its mean" ablation: all S
components are then the same Gaussian, and the spread is the decoder's alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pyro
import torch
from pyro.infer import Predictive
from pyro.poutine.messenger import Messenger
from pyro.poutine.util import site_is_subsample

__all__ = ["Prediction", "predict", "log_likelihood", "mixture_log_prob", "mixture_draws"]


@dataclass
class Prediction:
    """Predictions in metres (ego offset from its position at t0)."""

    samples: torch.Tensor  # [S, B, Nt, d]
    loc: torch.Tensor  # [S, B, Nt, d] mixture component means
    scale: torch.Tensor  # [S, B, Nt, d] mixture component standard deviations
    mask: torch.Tensor  # [B, Nt]

    @property
    def mean(self) -> torch.Tensor:  # [B, Nt, d]
        return self.loc.mean(0)

    @property
    def std(self) -> torch.Tensor:  # [B, Nt, d] exact mixture standard deviation
        second = (self.scale**2 + self.loc**2).mean(0)
        return (second - self.mean**2).clamp_min(0).sqrt()


def _normalised(model, batch):
    if model.normalizer is None:
        raise ValueError(f"{model.name}: no normaliser (the model has not been fitted)")
    return model.normalizer.transform(batch)


class _LatentAtMean(Messenger):
    """Every unobserved continuous sample site but the targets ``y`` takes its distribution's
    mean. The draw of a K-mode model's mode (site ``mode`` or ``mode_u``) is no latent of the
    ablation and stays drawn."""

    def _pyro_sample(self, msg):
        if site_is_subsample(msg):  # a plate's index site, not a random variable
            return
        if msg["fn"].support.is_discrete or msg["infer"].get("mode_draw"):
            return
        if msg["name"] != "y" and not msg["is_observed"] and msg["value"] is None:
            msg["value"] = msg["fn"].mean


@torch.no_grad()
def predict(
    model, batch, num_samples: int = 64, seed: int | None = None, latent_at_mean: bool = False
) -> Prediction:
    """S samples of y_T for a (raw, un-normalised) batch, via ``pyro.infer.Predictive``
    (``latent_at_mean``: z at the mean of q(z | s_C) rather than sampled)."""
    if not isinstance(num_samples, int) or isinstance(num_samples, bool) or num_samples < 1:
        raise ValueError(f"predict: num_samples must be an integer >= 1, got {num_samples!r}")
    if getattr(model, "normalizer", None) is None:
        raise ValueError(f"predict: {model.name} has no normaliser; train it (fit) or load a run")
    model.eval()
    device = next(iter(model.buffers()), next(iter(model.parameters()), None))
    if device is not None:
        batch = batch.to(device.device)
    nb = _normalised(model, batch).without_targets()

    dev = nb.yc.device

    def seeded(*args, **kwargs):
        # reseed at each run of the model: Predictive runs it unvectorised to count its plates
        # and read the sites' shapes, and those runs must not shift the stream (z would then
        # depend on padding). Only torch's generator of the data's device: the draws use no
        # other, and torch.manual_seed would also queue a CUDA seeding with a captured stack
        # (1.5 ms a call on a machine without CUDA; 3 calls per prediction)
        if seed is not None:
            torch.default_generator.manual_seed(seed)
            if dev.type == "cuda":
                torch.cuda.manual_seed(seed)
            elif dev.type == "mps":
                torch.mps.manual_seed(seed)
        if latent_at_mean:
            with _LatentAtMean():
                return model.model(*args, **kwargs)
        return model.model(*args, **kwargs)

    with pyro.get_param_store().scope():  # never mix in parameters of other runs
        enc = model.encode_for_prediction(nb)  # what does not depend on the samples, once
        pred = Predictive(
            seeded, num_samples=num_samples, return_sites=("y", "y_loc", "y_scale"), parallel=True
        )
        out = pred(nb, enc)
    s = model.normalizer.y_scale_t(nb.yc)  # [d]
    shape = (num_samples, *nb.mask_t.shape, nb.yc.shape[-1])
    off = batch.frame_offsets()
    shift = 0.0 if off is None else off[1]  # [B, Nt, d] back from the model's frame to the road
    return Prediction(
        samples=out["y"].reshape(shape) * s + shift,
        loc=out["y_loc"].expand(shape) * s + shift,
        scale=out["y_scale"].expand(shape) * s,
        mask=nb.mask_t,
    )


def mixture_draws(loc, scale, n: int, seed: int = 0) -> torch.Tensor:
    """``n`` draws from the predictive mixture of S Gaussian components per point.

    ``loc, scale [S, B, Nt, d]`` (a :class:`Prediction`'s) -> ``[n, B, Nt, d]``: a component
    index uniform over S per draw and point, then its Gaussian. Cheap (no model run), so a PIT
    drawn from these takes ``n + 1`` values rather than the ``S + 1`` of the S samples.
    """
    g = torch.Generator(device=loc.device).manual_seed(seed)
    S = loc.shape[0]
    k = torch.randint(S, (n, *loc.shape[1:]), generator=g, device=loc.device)  # [n, B, Nt, d]
    eps = torch.randn(k.shape, generator=g, device=loc.device, dtype=loc.dtype)
    return loc.gather(0, k) + scale.gather(0, k) * eps  # [n, B, Nt, d]


def mixture_log_prob(loc, scale, y) -> torch.Tensor:
    """log of the equal-weight Gaussian mixture at y; loc/scale [S, B, Nt, d], y [B, Nt, d].

    Returns [B, Nt] (the d coordinates are joint within each component).
    """
    lp = torch.distributions.Normal(loc, scale).log_prob(y).sum(-1)  # [S, B, Nt]
    return torch.logsumexp(lp, 0) - math.log(loc.shape[0])


@torch.no_grad()
def log_likelihood(
    model,
    batch,
    num_samples: int = 64,
    seed: int | None = None,
    prediction: Prediction | None = None,
) -> torch.Tensor:
    """Per-point predictive log-likelihood log p(y_t | C) in nats, y in metres, [B, Nt].

    Estimated by log-mean-exp over S samples of z from q(z | s_C); padded points hold 0.
    """
    if batch.yt is None:
        raise ValueError("log_likelihood needs the targets (batch.yt)")
    batch.check_finite()
    pred = prediction or predict(model, batch, num_samples, seed)
    yt = batch.yt.to(pred.loc.device)
    ll = mixture_log_prob(pred.loc, pred.scale, yt)
    return ll * pred.mask
