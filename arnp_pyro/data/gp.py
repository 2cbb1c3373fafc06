"""1-D Gaussian-process regression tasks: the standard benchmark of the neural-process family.

The protocol of the "bootstrapping neural processes" code base (Lee et al. 2020): a kernel with
length scale ~ U(0.1, 0.6) and output scale ~ U(0.1, 1.0) per task, observation noise s.d.
0.02, inputs x ~ U(-2, 2), per batch a random number of context points (3..46) and of further
target points (3..50 - context). Targets are the context points followed by the others, as in
that code base, so one prediction gives the context and the target log-likelihoods.

Kernels: ``rbf``, ``matern52`` and ``periodic`` (period ~ U(0.1, 0.5), as the reference code
base draws it), in plain torch. The exact GP posterior with the true hyperparameters is the
ceiling (:func:`gp_predictive_ll`).

Tasks come as :class:`~arnp_pyro.data.tasks.Batch` with windows of one frame of one feature
(``xc [B, Nc, 1, 1]``), so every model of the NP family takes them unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .tasks import Batch

__all__ = ["GPTaskConfig", "KERNELS", "kernel_matrix", "sample_gp_batch", "gp_predictive_ll"]

KERNELS = ("rbf", "matern52", "periodic")


@dataclass
class GPTaskConfig:
    kernel: str = "rbf"
    lengthscale: tuple = (0.1, 0.6)
    outputscale: tuple = (0.1, 1.0)
    period: tuple = (0.1, 0.5)  # the reference code base's range
    noise_sd: float = 0.02
    x_range: tuple = (-2.0, 2.0)
    max_points: int = 50
    min_context: int = 3
    min_target: int = 3

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.max_points < self.min_context + self.min_target:
            raise ValueError("max_points must leave room for min_context + min_target points")


def kernel_matrix(kind: str, x1, x2, lengthscale, outputscale, period=None) -> torch.Tensor:
    """k(x1, x2) for batches: x1 [B, n, 1], x2 [B, m, 1], hyperparameters [B] -> [B, n, m]."""
    d = (x1 - x2.transpose(-1, -2)).abs()  # [B, n, m]
    ls = lengthscale[:, None, None]
    var = outputscale[:, None, None] ** 2
    if kind == "rbf":
        return var * torch.exp(-0.5 * (d / ls) ** 2)
    if kind == "matern52":
        r = math.sqrt(5.0) * d / ls
        return var * (1 + r + r**2 / 3) * torch.exp(-r)
    if kind == "periodic":
        p = period[:, None, None]
        return var * torch.exp(-2 * torch.sin(math.pi * d / p) ** 2 / ls**2)
    raise ValueError(f"unknown kernel {kind!r}")


def _uniform(lo_hi, n, gen, dtype):
    lo, hi = lo_hi
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=dtype)


def sample_gp_batch(cfg: GPTaskConfig, batch_size: int, generator: torch.Generator):
    """One batch of GP tasks: (Batch, hyperparameters dict of [B] tensors).

    ``batch.xt`` / ``batch.yt`` hold the context points first (``Nc`` of them), then the others
    (``batch.targets_hold_context``: the posterior q(z | s_T) reads every point once).
    """
    g = generator
    nc = int(torch.randint(cfg.min_context, cfg.max_points - cfg.min_target + 1, (1,), generator=g))
    nt = int(torch.randint(cfg.min_target, cfg.max_points - nc + 1, (1,), generator=g))
    n = nc + nt
    B = batch_size
    x = _uniform(cfg.x_range, (B, n, 1), g, torch.float64)  # [B, n, 1]
    hyp = {
        "lengthscale": _uniform(cfg.lengthscale, (B,), g, torch.float64),
        "outputscale": _uniform(cfg.outputscale, (B,), g, torch.float64),
        "period": _uniform(cfg.period, (B,), g, torch.float64),
    }
    K = kernel_matrix(cfg.kernel, x, x, hyp["lengthscale"], hyp["outputscale"], hyp["period"])
    K = K + (cfg.noise_sd**2 + 1e-8) * torch.eye(n, dtype=K.dtype)
    eps = torch.randn(B, n, 1, generator=g, dtype=torch.float64)
    y = torch.linalg.cholesky(K) @ eps  # [B, n, 1]
    x, y = x.float(), y.float()
    batch = Batch(
        xc=x[:, :nc, None],  # [B, Nc, 1, 1]
        yc=y[:, :nc],  # [B, Nc, 1]
        xt=x[:, :, None],  # [B, N, 1, 1]: context first, then the other targets
        yt=y,  # [B, N, 1]
        mask_c=torch.ones(B, nc, dtype=torch.bool),
        mask_t=torch.ones(B, n, dtype=torch.bool),
        t0=torch.zeros(B),
        lead=torch.zeros(B, n),
        targets_hold_context=True,
    )
    return batch, {**hyp, "n_context": nc}


def gp_predictive_ll(cfg: GPTaskConfig, batch: Batch, hyp: dict) -> torch.Tensor:
    """Per-point log p(y_t | context) [B, N] under the exact GP posterior (true hyperparameters,
    noisy observations), the ceiling of any model on these tasks."""
    xc = batch.xc[:, :, 0].double()  # [B, Nc, 1]
    yc = batch.yc.double()
    xt = batch.xt[:, :, 0].double()  # [B, N, 1]
    yt = batch.yt.double()
    args = (hyp["lengthscale"], hyp["outputscale"], hyp["period"])
    Kcc = kernel_matrix(cfg.kernel, xc, xc, *args)
    Kcc = Kcc + cfg.noise_sd**2 * torch.eye(xc.shape[1], dtype=Kcc.dtype)
    Ktc = kernel_matrix(cfg.kernel, xt, xc, *args)  # [B, N, Nc]
    L = torch.linalg.cholesky(Kcc)
    alpha = torch.cholesky_solve(yc, L)  # [B, Nc, 1]
    mu = Ktc @ alpha  # [B, N, 1]
    v = torch.linalg.solve_triangular(L, Ktc.transpose(-1, -2), upper=False)  # [B, Nc, N]
    prior = args[1][:, None] ** 2  # k(x, x) = outputscale^2 for all three kernels
    var = (prior - (v**2).sum(-2)).clamp_min(1e-12) + cfg.noise_sd**2  # [B, N]
    lp = torch.distributions.Normal(mu[..., 0], var.sqrt()).log_prob(yt[..., 0])
    return lp.float()
