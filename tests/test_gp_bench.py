"""The GP regression benchmark of the NP family: its task sampler, its ceiling, a small run."""

import math

import pytest
import torch

from arnp_pyro.data.gp import GPTaskConfig, gp_predictive_ll, kernel_matrix, sample_gp_batch
from arnp_pyro.experiments.gp_bench import GPBenchConfig, gp_bench


def test_sampler_follows_the_protocol():
    cfg = GPTaskConfig()
    g = torch.Generator().manual_seed(0)
    periods = []
    for _ in range(20):
        b, hyp = sample_gp_batch(cfg, 16, g)
        nc, n = hyp["n_context"], b.xt.shape[1]
        assert 3 <= nc <= 47 and 3 <= n - nc and n <= 50
        assert b.xc.shape == (16, nc, 1, 1) and b.xt.shape == (16, n, 1, 1)
        assert torch.equal(b.xt[:, :nc], b.xc) and torch.equal(b.yt[:, :nc], b.yc)
        assert (b.xt.abs() <= 2).all()
        assert ((hyp["lengthscale"] >= 0.1) & (hyp["lengthscale"] <= 0.6)).all()
        periods.append(hyp["period"])
    # the reference code base's periodic tasks: period ~ U(0.1, 0.5), over the whole range
    periods = torch.cat(periods)
    assert periods.min() >= 0.1 and periods.max() <= 0.5
    assert periods.min() < 0.15 and periods.max() > 0.45
    # same seed, same tasks
    a, _ = sample_gp_batch(cfg, 4, torch.Generator().manual_seed(3))
    c, _ = sample_gp_batch(cfg, 4, torch.Generator().manual_seed(3))
    assert torch.equal(a.yt, c.yt)


@pytest.mark.parametrize("kind", ["rbf", "matern52", "periodic"])
def test_kernels_are_valid_covariances(kind):
    x = torch.linspace(-2, 2, 30, dtype=torch.float64)[None, :, None]
    one = torch.ones(1, dtype=torch.float64)
    K = kernel_matrix(kind, x, x, 0.3 * one, 0.8 * one, 1.1 * one)
    assert torch.allclose(
        torch.diagonal(K, dim1=-2, dim2=-1), torch.full((1, 30), 0.64, dtype=K.dtype)
    )
    assert torch.linalg.eigvalsh(K + 1e-9 * torch.eye(30)).min() > -1e-8


def test_exact_gp_ceiling_by_hand():
    """One context point, RBF kernel: the predictive at x is N(k y_c / (s^2 + n^2), s^2 + n^2
    - k^2 / (s^2 + n^2)) with k = s^2 exp(-d^2 / 2 l^2)."""
    cfg = GPTaskConfig()
    b, hyp = sample_gp_batch(cfg, 1, torch.Generator().manual_seed(1))
    b.xc, b.yc = b.xc[:, :1], b.yc[:, :1]
    b.mask_c = b.mask_c[:, :1]
    ll = gp_predictive_ll(cfg, b, hyp)[0]
    s2, n2 = float(hyp["outputscale"][0]) ** 2, cfg.noise_sd**2
    ls = float(hyp["lengthscale"][0])
    xc, yc = float(b.xc[0, 0, 0, 0]), float(b.yc[0, 0, 0])
    for j in (0, 1, 5):
        x, y = float(b.xt[0, j, 0, 0]), float(b.yt[0, j, 0])
        k = s2 * math.exp(-((x - xc) ** 2) / (2 * ls**2))
        mu, var = k * yc / (s2 + n2), s2 + n2 - k**2 / (s2 + n2)
        want = -0.5 * math.log(2 * math.pi * var) - (y - mu) ** 2 / (2 * var)
        assert float(ll[j]) == pytest.approx(want, abs=1e-4)


def test_small_anp_beats_the_gp_prior_and_stays_below_the_exact_gp():
    r = gp_bench(
        GPBenchConfig(
            steps=300,
            lr=2e-3,
            eval_batches=10,
            eval_samples=16,
            kernels=("rbf",),
            model_config={"hidden": [64, 64], "decoder_hidden": [64, 64], "latent_dim": 32},
        )
    )
    k = r["kernels"]["rbf"]
    assert k["model"]["target_ll"] > k["gp_prior"]["target_ll"] + 0.25, k
    assert k["model"]["context_ll"] > k["gp_prior"]["context_ll"] + 0.5, k
    assert k["exact_gp"]["target_ll"] > k["model"]["target_ll"]
    assert r["training"]["ms_per_step"] > 0


def test_the_gp_training_loop_registers_nothing(monkeypatch):
    """Its optimiser holds the module's parameters, as in fit's loop: no pyro.module per step
    (a share of Pyro's overhead in the step time), and the model registers again afterwards."""
    import pyro

    from arnp_pyro.experiments.gp_bench import GP_MODEL_DEFAULTS, train_on_gp
    from arnp_pyro.models import build

    calls = []
    monkeypatch.setattr(pyro, "module", lambda *a, **k: calls.append(a[0]))
    cfg = GPBenchConfig(steps=3, model_config={"hidden": [16], "decoder_hidden": [16]})
    model = build("anp", {**GP_MODEL_DEFAULTS, **cfg.model_config}, seed=0)
    train_on_gp(model, cfg)
    assert calls == [] and model.registers
    with pytest.raises(RuntimeError), model.unregistered():
        raise RuntimeError("a failed step")
    assert model.registers  # restored on the way out of a failure too
    model.register()
    assert calls == ["anp"]


def test_the_posterior_reads_every_gp_point_once():
    """GP targets begin with the context points themselves: q(z | s_T) is the latent encoder on
    the targets alone (the reference ANP's posterior over all points), not on the context
    twice; trajectory batches (targets apart from the context) still join the two sets."""
    from dataclasses import replace

    import pyro.poutine as poutine

    from arnp_pyro.data.gp import GPTaskConfig, sample_gp_batch
    from arnp_pyro.experiments.gp_bench import GP_MODEL_DEFAULTS, identity_normalizer
    from arnp_pyro.models import build

    model = build("anp", {**GP_MODEL_DEFAULTS, "hidden": [16], "latent_dim": 4}, seed=0)
    model.normalizer = identity_normalizer()
    batch, hyp = sample_gp_batch(GPTaskConfig(), 3, torch.Generator().manual_seed(0))
    assert batch.targets_hold_context and hyp["n_context"] < batch.xt.shape[1]

    def posterior(b):
        site = poutine.trace(model.guide).get_trace(b, model.encode(b)).nodes["z"]["fn"]
        return site.base_dist.loc, site.base_dist.scale  # [B, 1, dz]

    hc, ht = model.encode(batch)
    every_point_once = model.latent_encoder(ht, batch.yt, batch.mask_t)
    for got, want in zip(posterior(batch), every_point_once, strict=True):
        assert torch.allclose(got, want)
    apart = replace(batch, targets_hold_context=False)  # a trajectory-like batch
    joined = model.latent_encoder(torch.cat([hc, ht], 1), torch.cat([apart.yc, apart.yt], 1),
                                  torch.cat([apart.mask_c, apart.mask_t], 1))  # fmt: skip
    for got, want in zip(posterior(apart), joined, strict=True):
        assert torch.allclose(got, want)
    assert not torch.allclose(posterior(apart)[0], every_point_once[0])
