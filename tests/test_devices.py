"""Nothing in a model is pinned to the CPU: every tensor a model's code makes follows its inputs.

These machines have no GPU, so the check runs on the CPU with PyTorch's default device set to
``meta`` while a model's own code runs (``encode``, ``model``, ``guide``): a tensor made there
without ``device=x.device`` lands on ``meta``, and the first operation mixing it with the data's
CPU tensors fails. The data pipeline itself runs outside (it builds CPU batches that ``fit`` and
``predict`` move to the model's device). The command line's ``--device`` path is run in
``tests/test_cli.py`` (train and predict with ``--device cpu``; unknown or absent devices
refused).
"""

from __future__ import annotations

import functools

import pytest
import torch
from test_models_contract import SMALL

from arnp_pyro.data import TaskSet
from arnp_pyro.inference import FitConfig, fit, log_likelihood, predict
from arnp_pyro.models import REGISTRY, build

BIG = 10**9


def _guard(model):
    """Run the model's own methods with factory functions defaulting to the meta device."""
    for name in ("encode", "model", "guide"):
        method = getattr(model, name)

        @functools.wraps(method)
        def on_meta(*args, _method=method, **kwargs):
            with torch.device("meta"):
                return _method(*args, **kwargs)

        setattr(model, name, on_meta)
    return model


@pytest.fixture(scope="module")
def tasks(small_sim):
    s = small_sim.with_split(seed=0)
    return TaskSet(s.split("train")), TaskSet(s.split("test"))


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_model_code_makes_every_tensor_on_its_inputs_device(name, tasks):
    tr, te = tasks
    m = build(name, SMALL[name], seed=0)
    fit(m, tr, None, FitConfig(steps=1, batch_size=4, val_every=BIG, log_every=BIG,
        checkpoint_every=BIG), progress=False)  # fmt: skip
    _guard(m)
    if m.trainable:  # training steps, then a validation (predict inside fit)
        cfg = FitConfig(steps=2, batch_size=4, val_every=2, log_every=2, val_tasks=4,
                        val_samples=2, checkpoint_every=BIG)  # fmt: skip
        fit(m, tr, te, cfg, progress=False)
    b = te.batch(te.eval_pairs[:3])
    p = predict(m, b, 4, seed=0)
    ll = log_likelihood(m, b, prediction=p)
    assert p.loc.device.type == "cpu" and torch.isfinite(ll[b.mask_t]).all()


def test_the_guard_catches_a_tensor_made_without_a_device(tasks, monkeypatch):
    """The check can fail: a model making one tensor without ``device=`` is caught."""
    from arnp_pyro.models.base import ForecastModel

    tr, te = tasks
    m = build("cv", seed=0)
    fit(m, tr, None, FitConfig(), progress=False)
    emit = ForecastModel.emit

    def pinned(self, batch, loc, scale):
        return emit(self, batch, loc + torch.zeros(loc.shape[-1]), scale)  # no device=

    monkeypatch.setattr(ForecastModel, "emit", pinned)
    predict(m, te.batch(te.eval_pairs[:2]), 2, seed=0)  # unguarded: runs
    _guard(m)
    with pytest.raises((RuntimeError, NotImplementedError)):
        predict(m, te.batch(te.eval_pairs[:2]), 2, seed=0)
