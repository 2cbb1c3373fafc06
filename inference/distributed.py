"""Data-parallel training with ``torch.distributed`` (DDP), launched by ``torchrun``.

Each process draws the same global batch (one generator seeded alike on every rank) and keeps
its share (every ``world_size``-th task from its rank on); the objective of its share
(``FitConfig.objective``: the predictive objective by default, eq. 5's ``Trace_ELBO`` with
``"trace"``), divided by the global number of valid target points, is the forward of a small
module wrapped in ``DistributedDataParallel`` (the Pyro model/guide pair inside a torch loop,
through the objective's ``differentiable_loss``, as Pyro's own distributed examples do). DDP
averages the gradients over the ranks, so with the loss scaled by ``world_size`` each step is the
step of one process on the whole global batch: for a model without a latent variable the loss
trajectory equals the single-process one up to float rounding (tested with 2 CPU processes over
gloo); with a latent variable each rank draws its own z, so it equals it in distribution.

A script runs it inside ``with process_group() as (rank, world):``, which joins the group
``torchrun`` describes and leaves it before the process exits.

Several machines: ``torchrun --nnodes N --node-rank R --master-addr HOST --master-port PORT
--nproc-per-node P -m arnp_pyro.cli train --distributed ...`` on each machine (gloo on CPUs,
NCCL on GPUs); rank 0 writes the run folder, which a single process loads as any other run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import pyro
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from arnp_pyro.data.tasks import Normalizer, TaskSet

from .checkpoint import save_checkpoint, write_run_config
from .svi import FitConfig, guide_for, make_elbo, run_record

__all__ = ["ELBOLoss", "fit_distributed", "process_group"]


class ELBOLoss(nn.Module):
    """``forward(batch, n_points)``: the negative ELBO of ``batch`` over ``n_points`` (the global
    number of valid target points), as a module for DDP to wrap."""

    def __init__(self, model, elbo, guide=None):
        super().__init__()
        self.model = model
        self.elbo = elbo
        self.guide = guide or model.guide  # :func:`guide_for` the objective

    def forward(self, batch, n_points):
        enc = self.model.encode(batch)
        return self.elbo.differentiable_loss(self.model.model, self.guide, batch, enc) / n_points


@contextmanager
def process_group(backend: str | None = None) -> Iterator[tuple[int, int]]:
    """``with process_group() as (rank, world):`` joins the process group ``torchrun`` describes
    (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``, ``MASTER_PORT``; gloo on CPUs, NCCL where CUDA is
    present) for the block and leaves it at the end, also on an error. A process that exits still
    in a gloo group can abort in the teardown of gloo's threads ("terminate called without an
    active exception", pytorch/pytorch#190489): 30 of 200 processes did without the leave, none
    of 200 with it (``bench/gloo_teardown.py``). A group joined before the block is the
    caller's, and stays."""
    joined = not dist.is_initialized()
    if joined:
        dist.init_process_group(backend or ("nccl" if torch.cuda.is_available() else "gloo"))
    try:
        yield dist.get_rank(), dist.get_world_size()
    finally:
        if joined:
            dist.destroy_process_group()


def fit_distributed(
    model, train: TaskSet, config: FitConfig | None = None, run_dir=None, device=None
) -> list[float]:
    """Train ``model`` on ``train`` across the process group; returns the per-step losses of
    the global batch (nats per target point). Rank 0 writes ``run_dir`` (config and final
    checkpoint, loadable by :func:`~arnp_pyro.inference.load_run`)."""
    cfg = config or FitConfig()
    if not model.trainable:
        raise ValueError(f"{model.name} is fitted in closed form; train it with fit()")
    rank, world = dist.get_rank(), dist.get_world_size()
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} is not a multiple of {world} processes")
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    device = torch.device(device) if device is not None else torch.device("cpu")
    pyro.clear_param_store()
    pyro.set_rng_seed(cfg.seed + rank)  # each rank its own z; the batches come from `gen`
    gen = torch.Generator().manual_seed(cfg.seed)  # the same global batch on every rank
    if model.normalizer is None:
        model.normalizer = Normalizer.fit(train, seed=cfg.seed)
    norm = model.normalizer
    model.fit_mean_function(train, norm)  # deterministic: the same on every rank
    model.to(device)
    loss_mod = ELBOLoss(model, make_elbo(cfg, model.has_latent), guide_for(model, cfg))
    ddp = DistributedDataParallel(
        loss_mod, device_ids=[device.index] if device.type == "cuda" else None
    )
    optim = torch.optim.Adam(ddp.parameters(), lr=cfg.lr)
    losses = []
    model.train()
    t0 = time.time()
    for step in range(cfg.steps):
        pairs = train.sample_pairs(cfg.batch_size, gen)
        mine = norm.transform(train.batch(pairs[rank::world])).to(device)
        n_points = mine.mask_t.sum().to(mine.xc.dtype)
        dist.all_reduce(n_points)  # the global batch's valid target points
        n_points = n_points.clamp_min(1)
        model.kl_beta = min(1.0, (step + 1) / cfg.kl_anneal_steps) if cfg.kl_anneal_steps else 1.0
        optim.zero_grad(set_to_none=True)
        loss = ddp(mine, n_points) * world  # DDP averages gradients: scale back to the sum
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ddp.parameters(), cfg.clip_norm)
        optim.step()
        total = loss.detach() / world
        dist.all_reduce(total)  # the global batch's loss, the same on every rank
        value = float(total)
        if not math.isfinite(value):
            raise RuntimeError(f"{model.name}: loss {value} at step {step + 1} (rank {rank})")
        losses.append(value)
    if rank == 0 and run_dir is not None:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        info = {"world_size": world, "backend": dist.get_backend()}
        record = run_record(model, train, cfg, distributed=info, completed=True)
        write_run_config(run_dir, {**record, "final_step": cfg.steps})
        extra = {"step": cfg.steps, "best_val_nll": None, "history": [], "fit_config": asdict(cfg),
                 "seconds": time.time() - t0, "losses": losses}  # fmt: skip
        model.to("cpu")
        save_checkpoint(run_dir / "checkpoint.pt", model, extra)
        save_checkpoint(run_dir / "best.pt", model, extra)
    dist.barrier()
    return losses
