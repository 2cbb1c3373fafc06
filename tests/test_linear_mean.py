"""ARNP over the linear floor's mean (``mean_function="linear"``, registered as ``arnp-blr``)."""

from dataclasses import replace

import pytest
import torch

from arnp_pyro.data import Normalizer, TaskSet
from arnp_pyro.inference import FitConfig, fit, load_run, predict
from arnp_pyro.models import build

torch.set_num_threads(1)

SMALL = {"rnn_hidden": 16, "hidden": [32, 32], "decoder_hidden": [32], "latent_dim": 8,
         "n_heads": 2}  # fmt: skip
FIT = dict(batch_size=8, lr=3e-3, val_every=5, log_every=5, checkpoint_every=5, val_tasks=8,
           val_samples=2)  # fmt: skip


@pytest.fixture(scope="module")
def split(small_sim):
    s = small_sim.with_split(seed=1)
    return TaskSet(s.split("train")), TaskSet(s.split("val")), TaskSet(s.split("test"))


def _blr_on(tasks, normalizer):
    """The floor itself, fitted on the same tasks in the same units."""
    blr = build("blr", {})
    blr.normalizer = normalizer
    blr.fit_closed_form(tasks, normalizer)
    return blr


def test_the_mean_is_the_floor_fitted_on_the_training_tasks_and_cv_before(split):
    tr, _, te = split
    m = build("arnp-blr", SMALL, seed=0)
    norm = Normalizer.fit(tr)
    b = norm.transform(te.batch(te.eval_pairs[:6]))
    # unfitted: the floor with zero weights, the constant-velocity extrapolation
    assert torch.equal(m.mean(b), m.context_velocity_extrapolation(b))
    m.fit_mean_function(tr, norm)
    want = _blr_on(tr, norm).predict_loc_scale(b)[0]
    assert torch.allclose(m.mean(b), want)
    assert not torch.allclose(want, m.context_velocity_extrapolation(b), atol=1e-3)
    # the decoder's output is added to it: with the output layer zeroed, loc is the floor's mean
    out = [mod for mod in m.decoder.modules() if isinstance(mod, torch.nn.Linear)][-1]
    with torch.no_grad():
        out.weight.zero_()
        out.bias.zero_()
    hc, ht = m.encode(b)
    loc, _ = m.decode(b, hc, ht, torch.zeros(b.xc.shape[0], 1, m.config.latent_dim))
    assert torch.allclose(loc, want, atol=1e-6)


def test_the_mean_reads_no_future(split):
    """Counterfactual: another future (targets and the target frames' inputs) leaves the mean
    function where it was."""
    tr, _, te = split
    m = build("arnp-blr", SMALL, seed=0)
    norm = Normalizer.fit(tr)
    m.fit_mean_function(tr, norm)
    b = norm.transform(te.batch(te.eval_pairs[:6]))
    g = torch.Generator().manual_seed(0)
    other = replace(b, yt=b.yt + torch.randn(b.yt.shape, generator=g) * 3,
                    xt=b.xt + torch.randn(b.xt.shape, generator=g) * 3)  # fmt: skip
    assert torch.equal(m.mean(b), m.mean(other))


def test_fit_fits_the_floor_saves_it_and_a_fine_tuning_fits_it_again(split, small_sim, tmp_path):
    tr, va, te = split
    m = build("arnp-blr", SMALL, seed=0)
    fit(m, tr, va, FitConfig(steps=5, seed=0, **FIT), run_dir=tmp_path / "run", progress=False)
    b = m.normalizer.transform(te.batch(te.eval_pairs[:4]))
    assert torch.allclose(m.mean(b), _blr_on(tr, m.normalizer).predict_loc_scale(b)[0])
    # the run keeps the fitted floor: the loaded model predicts as the fitted one does
    loaded, _, _ = load_run(tmp_path / "run", which="last")
    raw = te.batch(te.eval_pairs[:4])
    assert torch.equal(predict(m, raw, 3, seed=1).loc, predict(loaded, raw, 3, seed=1).loc)
    # fine-tuning on other tasks (the pretraining's normaliser kept) fits the floor on those
    other = TaskSet(small_sim.with_split(seed=5).split("train"))
    fit(loaded, other, None, FitConfig(steps=2, seed=0, **FIT), progress=False)
    assert torch.allclose(loaded.mean(b), _blr_on(other, m.normalizer).predict_loc_scale(b)[0])


def test_a_linear_mean_needs_trajectory_tasks():
    # refused with the config, before any work
    with pytest.raises(ValueError, match="mean_function='linear' needs trajectory tasks"):
        build("arnp-blr", {**SMALL, "n_features": 1, "y_dim": 1}, seed=0)


def test_jobs_every_model_leaves_the_variant_out():
    """``arnp reproduce``'s default (every registered model) does not train arnp-blr too: a
    variant is asked for by name."""
    from arnp_pyro.experiments.common import all_models
    from arnp_pyro.experiments.reproduce import ReproduceConfig

    assert "arnp" in all_models() and "arnp-blr" not in all_models()
    assert "arnp-blr" not in ReproduceConfig().models
