"""The reference ANP of the bnp code base (Lee et al. 2020), run on this repository's GP tasks.

This repository neither ships nor downloads that code base: ``--reference DIR`` names the
``regression/`` folder of a local checkout. Its ``ANP`` is trained with its own loop (Adam, the
loss of its ``forward``) and scored with its own ``forward`` in eval mode (``tar_ll`` and
``ctx_ll``: the log-mean-exp over ``num_samples`` draws of z, averaged per point), on the same
batches the project's models see, so both sides of ``bench/gp_regression.py`` rest on the same
tasks. ``bench/gp_step_time.py`` times its step from here too.
"""

from __future__ import annotations

import importlib
import sys
import types
from pathlib import Path

import torch

from arnp_pyro.data.gp import GPTaskConfig, sample_gp_batch
from arnp_pyro.experiments.gp_bench import GPBenchConfig, gp_training_loop

__all__ = ["load_reference", "reference_fields", "train_reference", "evaluate_reference"]


def load_reference(folder: str | Path):
    """The reference ``ANP`` class from the bnp code base's ``regression/`` folder. Its modules
    import each other as ``models.*`` and ``utils.*``; those two packages are set up to read
    from the folder alone (a ``models`` package elsewhere on the path, such as this
    repository's, cannot stand in) and removed from ``sys.modules`` afterwards. The folder is
    first on the path while it imports: bnp also imports ``attrdict``, whose PyPI release does
    not import on Python 3.10 and later, so a one-class ``attrdict.py`` there serves."""
    folder = Path(folder).resolve()
    if not (folder / "models" / "anp.py").is_file():
        raise SystemExit(f"--reference: {folder} has no models/anp.py (give bnp's regression/)")
    ours = ("models", "utils")
    saved = {k: sys.modules.pop(k) for k in list(sys.modules) if k.split(".")[0] in ours}
    sys.path.insert(0, str(folder))  # its other top-level imports (such as attrdict) too
    try:
        for name in ours:
            package = types.ModuleType(name)
            package.__path__ = [str(folder / name)]
            sys.modules[name] = package
        return importlib.import_module("models.anp").ANP
    finally:
        sys.path.remove(str(folder))
        for k in [k for k in sys.modules if k.split(".")[0] in ours]:
            del sys.modules[k]
        sys.modules.update(saved)


class _Fields(dict):
    __getattr__ = dict.__getitem__


def reference_fields(batch) -> _Fields:
    """A GP batch as the reference reads it: ``xc``, ``yc`` the context, ``x``, ``y`` every
    point, context first (as :func:`~arnp_pyro.data.gp.sample_gp_batch` orders them)."""
    return _Fields(xc=batch.xc[:, :, 0], yc=batch.yc, x=batch.xt[:, :, 0], y=batch.yt)


#: z samples of the reference's training step: its GP script's default (``--train_num_samples
#: 4``: the importance-weighted bound over four samples of z); its ``forward`` in training
#: mode needs the number (``num_samples > 1`` fails on None)
REFERENCE_TRAIN_SAMPLES = 4


def train_reference(anp_cls, steps: int, batch_size: int = 16, lr: float = GPBenchConfig.lr,
                    seed: int = 0, kernel: str = "rbf", progress: bool = False,
                    num_samples: int = REFERENCE_TRAIN_SAMPLES):  # fmt: skip
    """The reference's own training: its ``forward``'s loss with ``num_samples`` z samples (its
    script's default, :data:`REFERENCE_TRAIN_SAMPLES`) in the benchmark's loop
    (:func:`~arnp_pyro.experiments.gp_bench.gp_training_loop`: Adam with cosine decay, the same
    tasks at the same seed). Returns (model, {"ms_per_step", "final_loss"})."""
    torch.manual_seed(seed)
    model = anp_cls()
    model.train()
    loss_of = lambda batch: model(reference_fields(batch), num_samples=num_samples).loss  # noqa: E731
    out = gp_training_loop(loss_of, model.parameters(), steps, batch_size, lr, seed, kernel,
                           progress, "reference anp")  # fmt: skip
    return model, out


@torch.no_grad()
def evaluate_reference(model, kernel: str, eval_batches: int, eval_samples: int, seed: int = 0,
                       batch_size: int = 16) -> dict:  # fmt: skip
    """Context / target log-likelihood per point of the reference on the evaluation tasks of
    :func:`~arnp_pyro.experiments.gp_bench.evaluate_on_gp` (the same generator seed, so the
    same tasks), from its own ``forward`` in eval mode."""
    task = GPTaskConfig(kernel=kernel)
    gen = torch.Generator().manual_seed(10_000 + seed)  # as evaluate_on_gp
    torch.manual_seed(seed)
    model.eval()
    sums, counts = {"ctx": 0.0, "tar": 0.0}, {"ctx": 0, "tar": 0}
    for _ in range(eval_batches):
        batch, hyp = sample_gp_batch(task, batch_size, gen)
        nc, n = hyp["n_context"], batch.yt.shape[1]
        outs = model(reference_fields(batch), num_samples=eval_samples)
        b = batch.yt.shape[0]
        sums["ctx"] += float(outs.ctx_ll) * b * nc  # its means are per point
        sums["tar"] += float(outs.tar_ll) * b * (n - nc)
        counts["ctx"] += b * nc
        counts["tar"] += b * (n - nc)
    return {"context_ll": sums["ctx"] / counts["ctx"], "target_ll": sums["tar"] / counts["tar"]}
