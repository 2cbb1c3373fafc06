"""Training steps of one ARNP timed side by side: the library's Pyro step against plain PyTorch.

Four ways to take the same step (the same modules, batch, optimiser and eq. 5):

* ``pyro_svi``: ``pyro.infer.SVI.step`` with :class:`PerPointELBO` (``Trace_ELBO``) and Pyro's
  ``ClippedAdam`` (one optimiser per parameter, every parameter registered each step);
* ``pyro_loss``: ``Trace_ELBO().differentiable_loss`` inside a torch loop with the same
  ``ClippedAdam`` as a torch optimiser, no parameter registered with the param store: the step
  that :func:`arnp_pyro.inference.fit` takes;
* ``pyro_loss_module_rnn``: ``pyro_loss`` with the window encoder Φ through ``nn.GRU`` over
  every window (``share_frames = False``), not one input projection per frame;
* ``torch``: eq. 5 written by hand with ``torch.distributions`` (``z ~ q(z | s_T)`` by
  reparameterisation, the Gaussian log-likelihood of the valid targets, the Monte-Carlo KL
  ``log q(z | s_T) - log q(z | s_C)`` at that z), the same optimiser.

Each variant runs ``block`` steps in turn, ``repeats`` times (so drift hits all alike), on a
fixed list of prepared batches (batch construction is timed apart, ``data_ms``).
"""

from __future__ import annotations

import statistics
import time

import pyro
import torch
from pyro.infer import SVI, Trace_ELBO
from pyro.optim import ClippedAdam
from pyro.optim.clipped_adam import ClippedAdam as TorchClippedAdam
from torch.distributions import Normal

from arnp_pyro.data import Normalizer
from arnp_pyro.inference.svi import PerPointELBO
from arnp_pyro.models import build

__all__ = ["VARIANTS", "block_ratios", "interleaved_ms", "prepared_batches", "time_steps",
           "torch_eq5_loss"]  # fmt: skip

VARIANTS = ("pyro_svi", "pyro_loss", "pyro_loss_module_rnn", "torch")
LR = 1e-3


def prepared_batches(tasks, n: int, batch_size: int, seed: int = 0):
    """``n`` normalised training batches of ``batch_size`` tasks, and ms to build one."""
    norm = Normalizer.fit(tasks, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    t = time.perf_counter()
    out = [norm.transform(tasks.batch(tasks.sample_pairs(batch_size, gen))) for _ in range(n)]
    return norm, out, 1000 * (time.perf_counter() - t) / n


def torch_eq5_loss(model, batch) -> torch.Tensor:
    """Eq. 5 per valid target point, by hand: -(log p(y_T | z, h_T, r*) - KL_MC) / n."""
    hc, ht = model.encode(batch)  # [B, Nc, H], [B, Nt, H]
    prior_loc, prior_scale = model.latent_encoder(hc, batch.yc, batch.mask_c)  # [B, 1, dz]
    post_loc, post_scale = model.posterior(batch, hc, ht)  # [B, 1, dz] q(z | s_T)
    q, p = Normal(post_loc, post_scale), Normal(prior_loc, prior_scale)
    z = q.rsample()  # [B, 1, dz]
    loc, scale = model.decode(batch, hc, ht, z)  # [B, Nt, d]
    ll = (Normal(loc, scale).log_prob(batch.yt).sum(-1) * batch.mask_t).sum()
    kl = (q.log_prob(z) - p.log_prob(z)).sum()
    n = batch.mask_t.sum().clamp_min(1)
    return -(ll - kl) / n


def _stepper(variant: str, norm, batches, model_config: dict, seed: int):
    model = build("arnp", model_config, seed=seed)
    model.normalizer = norm
    model.train()
    model.phi.share_frames = variant != "pyro_loss_module_rnn"
    it = {"i": 0}

    def next_batch():
        b = batches[it["i"] % len(batches)]
        it["i"] += 1
        return b

    store = pyro.get_param_store()
    if variant == "pyro_svi":
        svi = SVI(model.model, model.guide, ClippedAdam({"lr": LR}), PerPointELBO(Trace_ELBO()))

        def block(n):
            with store.scope():  # each variant is named "arnp": its own store, per block
                for _ in range(n):
                    b = next_batch()
                    svi.step(b, model.encode(b))

        return block
    optim = TorchClippedAdam(model.parameters(), lr=LR)
    loss_fn = PerPointELBO(Trace_ELBO())

    def block(n):  # as in fit's loop: the optimiser holds the module's parameters
        with store.scope(), model.unregistered():
            for _ in range(n):
                b = next_batch()
                optim.zero_grad(set_to_none=True)
                if variant == "torch":
                    loss = torch_eq5_loss(model, b)
                else:
                    loss = loss_fn(model.model, model.guide, b, model.encode(b))
                loss.backward()
                optim.step()

    return block


def interleaved_ms(blocks: dict, block: int, repeats: int, warmup: int = 3) -> tuple[dict, dict]:
    """Each of ``blocks`` (name: a function taking a number of steps) run ``block`` steps in
    turn, ``repeats`` times, after ``warmup`` steps each, so that the machine's drift hits every
    variant alike: (median ms per step, every block's ms per step) by name."""
    for b in blocks.values():
        b(warmup)
    ms = {v: [] for v in blocks}
    for _ in range(repeats):
        for v, b in blocks.items():
            t = time.perf_counter()
            b(block)
            ms[v].append(1000 * (time.perf_counter() - t) / block)
    return {v: statistics.median(x) for v, x in ms.items()}, ms


def block_ratios(ours: list, theirs: list) -> dict:
    """Each block of ``ours`` over the block of ``theirs`` run just after it: the ratios, their
    median and range."""
    r = [a / b for a, b in zip(ours, theirs, strict=True)]
    return {"ratios": r, "median": statistics.median(r), "min": min(r), "max": max(r)}


def time_steps(norm, batches, model_config=None, block=10, repeats=5, seed=0, variants=VARIANTS):
    """Median ms per step of each variant over interleaved blocks, and every block's figure."""
    blocks = {v: _stepper(v, norm, batches, model_config or {}, seed) for v in variants}
    return interleaved_ms(blocks, block, repeats)
