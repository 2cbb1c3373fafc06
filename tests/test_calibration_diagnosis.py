"""The overconfidence diagnosis (``experiments/calibration_diagnosis.py``) checked on forecasts
whose answers are known in closed form, and run end to end on a tiny trained model."""

from __future__ import annotations

import math

import pytest
import torch
from study_scripts import load

from arnp_pyro.inference.evaluate import Forecasts

_group = load("calibration_diagnosis")._group
diagnose_split = load("calibration_diagnosis").diagnose_split


def _forecasts(a=0.6, s=0.8, sd_y=2.0, n=20000):
    """Two samples of z whose components sit at +-a with scale s: a mixture of variance
    a^2 + s^2; outcomes from N(0, sd_y^2)."""
    g = torch.Generator().manual_seed(0)
    loc = torch.tensor([-a, a]).view(2, 1, 1, 1).expand(2, n, 1, 2).contiguous()
    scale = torch.full((2, n, 1, 2), s)
    y = sd_y * torch.randn(n, 1, 2, generator=g)
    return Forecasts(loc, scale, loc.clone(), y, torch.ones(n, 1, dtype=torch.bool),
                     torch.full((n, 1), 3.0), [f"s{i}" for i in range(n)])  # fmt: skip


def test_the_numbers_of_a_known_mixture():
    f = _forecasts()
    r = _group(f, list(range(f.y.shape[0])), 0, [0.8, 0.8])
    assert r["latent_share"] == pytest.approx(0.36 / (0.36 + 0.64), abs=1e-6)
    assert r["pred_sd"] == pytest.approx(1.0, abs=1e-6)
    assert r["rmse"] == pytest.approx(2.0, rel=0.02)
    assert r["spread_ratio"] == pytest.approx(r["rmse"] / r["pred_sd"], rel=1e-9)
    assert r["at_floor"] == 1.0  # every scale at the floor given
    assert _group(f, list(range(100)), 0, [0.1, 0.1])["at_floor"] == 0.0
    # the mixture's 90 % interval is narrow for N(0, 4) outcomes: about 0.59 of them
    assert r["cov90"] == pytest.approx(0.59, abs=0.03)


def test_on_a_trained_model(small_sim):
    from arnp_pyro.data import TaskConfig, TaskSet
    from arnp_pyro.inference import FitConfig, fit
    from arnp_pyro.models import build

    s = small_sim.with_split(seed=0)
    tc = TaskConfig(eval_t0_step_s=2.0)
    tr, va = TaskSet(s.split("train"), tc), TaskSet(s.split("val"), tc)
    m = build("arnp", {"rnn_hidden": 16, "hidden": [32], "decoder_hidden": [32]}, seed=0)
    fit(m, tr, va, FitConfig(steps=5, val_every=5, log_every=5, seed=0), progress=False)
    r = diagnose_split(m, tr, num_samples=4, seed=0)
    assert r["all"]["n"] > 0 and 0.0 <= r["all"]["cov90"] <= 1.0
    assert r["all"]["kl"] >= 0.0 and math.isfinite(r["all"]["kl"])
    assert 0.0 <= r["all"]["latent_share"] <= 1.0
