"""The standard NP benchmark: train a model of the NP family on 1-D GP tasks and measure it.

Protocol (:mod:`arnp_pyro.data.gp`, after the "bootstrapping neural processes" code base):
train on RBF tasks, batch 16, Adam with cosine learning-rate decay, the model's Pyro model/guide
pair under the chosen objective (the predictive objective ``"ml"`` by default, as ``fit``;
``"trace"`` is eq. 5's ``Trace_ELBO``). The step is the objective's
``differentiable_loss`` inside a plain torch loop with one ``torch.optim.Adam`` over all
parameters (as Pyro's own distributed examples do): the same objective and update as
``SVI.step``, without one optimizer object per parameter. Evaluate on ``eval_batches`` x 16
fixed-seed tasks of each kernel with ``eval_samples`` samples of z: the log-likelihood per
point is the log-mean-exp over z, reported on the context points and on the other targets,
beside the exact GP posterior's (the ceiling) and the GP prior's with the true hyperparameters
(a model that ignores the context can at best reach it).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import pyro
import torch

from arnp_pyro.data.gp import KERNELS, GPTaskConfig, gp_predictive_ll, sample_gp_batch
from arnp_pyro.data.tasks import Normalizer
from arnp_pyro.inference.predict import log_likelihood
from arnp_pyro.inference.svi import FitConfig, PerPointELBO, guide_for, make_elbo

__all__ = [
    "GPBenchConfig",
    "GP_MODEL_DEFAULTS",
    "gp_training_loop",
    "train_on_gp",
    "evaluate_on_gp",
    "gp_bench",
]

#: the settings a trajectory model needs changed for 1-D regression: one input feature, one
#: output, no constant-velocity mean function
GP_MODEL_DEFAULTS = {"n_features": 1, "y_dim": 1, "mean_function": "zero"}


@dataclass
class GPBenchConfig:
    model: str = "anp"
    model_config: dict = field(
        default_factory=lambda: {"latent_self_attention": True, "det_self_attention": True}
    )
    train_kernel: str = "rbf"
    kernels: tuple = KERNELS
    steps: int = 5000
    batch_size: int = 16
    lr: float = 5e-4
    # the project's default objective (FitConfig.objective: the predictive objective), at the
    # 4 particles measured on this benchmark (docs/models.md); "trace" with 1 is eq. 5, the
    # reference ANP's ELBO
    objective: str = "ml"
    num_particles: int = 4
    eval_batches: int = 300
    eval_samples: int = 50
    seed: int = 0
    threads: int | None = 1


def identity_normalizer() -> Normalizer:
    return Normalizer(x_mean=[0.0], x_std=[1.0], y_scale=[1.0])


def gp_training_loop(
    loss_of,
    parameters,
    steps: int,
    batch_size: int,
    lr: float,
    seed: int,
    kernel: str = "rbf",
    progress: bool = False,
    desc: str = "",
) -> dict:
    """The benchmark's training loop, for any model: Adam with cosine decay over ``steps``, a
    fresh batch of GP tasks a step (its generator seeded with ``seed``), ``loss_of(batch)`` the
    step's loss. Returns ``{"ms_per_step", "final_loss"}`` (the mean of the last 100 steps);
    a non-finite loss stops it with an error naming ``desc``."""
    from tqdm.auto import tqdm

    task = GPTaskConfig(kernel=kernel)
    gen = torch.Generator().manual_seed(seed)
    optim = torch.optim.Adam(parameters, lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optim, T_max=max(steps, 1))
    losses = []
    t = time.perf_counter()
    for _ in tqdm(range(steps), disable=not progress, desc=desc):
        batch, _ = sample_gp_batch(task, batch_size, gen)
        optim.zero_grad(set_to_none=True)
        loss = loss_of(batch)
        loss.backward()
        optim.step()
        schedule.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise RuntimeError(f"GP benchmark: the loss of {desc} became {value}")
        losses.append(value)
    secs = time.perf_counter() - t
    tail = losses[-100:]
    return {"ms_per_step": 1000 * secs / max(steps, 1), "final_loss": sum(tail) / max(len(tail), 1)}


def train_on_gp(model, cfg: GPBenchConfig, progress: bool = False) -> dict:
    """SVI on freshly sampled GP tasks; returns the final losses and the ms per step."""
    model.normalizer = identity_normalizer()
    model.train()
    pyro.set_rng_seed(cfg.seed)
    fit_cfg = FitConfig(objective=cfg.objective, num_particles=cfg.num_particles)
    loss_fn = PerPointELBO(make_elbo(fit_cfg, model.has_latent))
    guide = guide_for(model, fit_cfg)
    # the optimiser holds the module's parameters: nothing to register, as in fit's loop
    with pyro.get_param_store().scope(), model.unregistered():
        return gp_training_loop(
            lambda batch: loss_fn(model.model, guide, batch, model.encode(batch)),
            model.parameters(), cfg.steps, cfg.batch_size, cfg.lr, cfg.seed, cfg.train_kernel,
            progress, f"{cfg.model} on GP",
        )  # fmt: skip


@torch.no_grad()
def evaluate_on_gp(model, kernel: str, cfg: GPBenchConfig) -> dict:
    """Context / target log-likelihood per point of a model, the exact GP and the GP prior."""
    task = GPTaskConfig(kernel=kernel)
    gen = torch.Generator().manual_seed(10_000 + cfg.seed)  # the same tasks for every model
    model.eval()
    sums = {k: 0.0 for k in ("ctx", "tar", "gp_ctx", "gp_tar", "prior_ctx", "prior_tar")}
    counts = {"ctx": 0, "tar": 0}
    for i in range(cfg.eval_batches):
        batch, hyp = sample_gp_batch(task, cfg.batch_size, gen)
        nc = hyp["n_context"]
        with pyro.get_param_store().scope():
            ll = log_likelihood(model, batch, cfg.eval_samples, seed=cfg.seed + i)  # [B, N]
        gp = gp_predictive_ll(task, batch, hyp)  # [B, N]
        sd = (hyp["outputscale"] ** 2 + task.noise_sd**2).sqrt().float()[:, None]
        prior = torch.distributions.Normal(0.0, sd).log_prob(batch.yt[..., 0])  # [B, N]
        for key, v in (("", ll), ("gp_", gp), ("prior_", prior)):
            sums[f"{key}ctx"] += float(v[:, :nc].sum())
            sums[f"{key}tar"] += float(v[:, nc:].sum())
        counts["ctx"] += batch.yt.shape[0] * nc
        counts["tar"] += batch.yt.shape[0] * (batch.yt.shape[1] - nc)
    out = {}
    for name, prefix in (("model", ""), ("exact_gp", "gp_"), ("gp_prior", "prior_")):
        out[name] = {
            "context_ll": sums[f"{prefix}ctx"] / counts["ctx"],
            "target_ll": sums[f"{prefix}tar"] / counts["tar"],
        }
    return out


def gp_bench(cfg: GPBenchConfig | None = None, progress: bool = False) -> dict:
    """Train ``cfg.model`` on RBF tasks and evaluate it on every kernel of ``cfg.kernels``."""
    from arnp_pyro.models import build

    cfg = cfg or GPBenchConfig()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    model = build(cfg.model, {**GP_MODEL_DEFAULTS, **cfg.model_config}, seed=cfg.seed)
    if not model.trainable:
        raise ValueError(f"the GP benchmark trains NP-family models; {cfg.model!r} is not one")
    train = train_on_gp(model, cfg, progress)
    return {
        "config": asdict(cfg),
        "training": train,
        "kernels": {k: evaluate_on_gp(model, k, cfg) for k in cfg.kernels},
    }
