"""The manoeuvre in the predictive: the tasks' manoeuvre labels (targets, never inputs), the
manoeuvre-mode decoder trained with them, and the calibration of lane-change probabilities."""

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine

from arnp_pyro.data import TaskSet, simulate
from arnp_pyro.data.tasks import MANOEUVRES, manoeuvre_of
from arnp_pyro.inference.evaluate import Forecasts
from arnp_pyro.inference.intent_calibration import (
    crossing_masses,
    intent_calibration,
    intent_outcomes,
)
from arnp_pyro.models import build

SMALL = {"rnn_hidden": 8, "hidden": [16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}
MODES = {**SMALL, "n_modes": 3, "mode_weights": "trajectory", "manoeuvre_modes": True}


@pytest.fixture(scope="module")
def tasks():
    return TaskSet(simulate(n_scenarios=10, seed=2))


def test_the_manoeuvre_label_is_the_change_whose_crossing_the_horizon_holds(tasks):
    b = tasks.batch(tasks.eval_pairs)
    t = tasks.tensors.t
    kinds = [tasks.tensors.kind[m] for m, _ in tasks.eval_pairs]
    t0 = [float(t[m, k]) for m, k in tasks.eval_pairs]
    want = [MANOEUVRES.index(manoeuvre_of(k, x, 4.0)) for k, x in zip(kinds, t0, strict=True)]
    assert b.manoeuvre.tolist() == want
    assert manoeuvre_of("left", -3.9, 4.0) == "left"
    assert manoeuvre_of("left", -4.1, 4.0) == "keep"  # the crossing is past the horizon
    assert manoeuvre_of("right", 0.5, 4.0) == "keep"  # crossed before t0
    assert tasks.batch(tasks.eval_pairs[:3], with_targets=False).manoeuvre is None
    assert b.without_targets().manoeuvre is None


def test_manoeuvre_modes_need_three_trajectory_modes():
    with pytest.raises(ValueError, match="manoeuvre_modes needs n_modes=3"):
        build("arnp", {**SMALL, "n_modes": 2, "mode_weights": "trajectory",
                       "manoeuvre_modes": True})  # fmt: skip
    with pytest.raises(ValueError, match="mode_weights='trajectory'"):
        build("arnp", {**SMALL, "n_modes": 3, "manoeuvre_modes": True})


def _log_prob(model, batch):
    pyro.set_rng_seed(0)
    nb = model.normalizer.transform(batch)
    guide = poutine.trace(model.prior_guide).get_trace(nb)
    tr = poutine.trace(poutine.replay(model.model, guide)).get_trace(nb)
    tr.compute_log_prob()
    return tr


def test_the_label_is_observed_and_picks_the_mode_the_outcome_is_scored_under(tasks):
    from arnp_pyro.data import Normalizer

    m = build("arnp", MODES, seed=0)
    m.normalizer = Normalizer.fit(tasks)
    b = tasks.batch(tasks.eval_pairs[:16])
    tr = _log_prob(m, b)
    assert tr.nodes["manoeuvre"]["is_observed"]
    assert torch.equal(tr.nodes["manoeuvre"]["value"][:, 0], b.manoeuvre)
    other = (b.manoeuvre + 1) % 3  # the labels changed, nothing else
    b2 = type(b)(**{**b.__dict__, "manoeuvre": other})
    tr2 = _log_prob(m, b2)
    assert not torch.allclose(tr.nodes["y"]["log_prob"], tr2.nodes["y"]["log_prob"])
    # without labels (a forecast) the mode is drawn from the weights, no label is read
    fc = _log_prob(m, b.without_targets())
    assert "manoeuvre" not in fc.nodes and "mode" in fc.nodes


def _forecasts(loc_lat, scale_lat, kind, t0) -> Forecasts:
    n = len(loc_lat)
    loc = torch.zeros(1, n, 30, 2)
    loc[0, :, :, 0] = torch.as_tensor(loc_lat, dtype=torch.float)[:, None]
    scale = torch.full((1, n, 30, 2), 1.0)
    scale[0, :, :, 0] = torch.as_tensor(scale_lat, dtype=torch.float)[:, None]
    lead = torch.arange(1, 31, dtype=torch.float).repeat(n, 1) * 0.1
    return Forecasts(loc, scale, loc.clone(), torch.zeros(n, 30, 2), torch.ones(n, 30,
                     dtype=torch.bool), lead, [str(i) for i in range(n)],
                     torch.as_tensor(t0, dtype=torch.float), ["x"] * n, list(kind))  # fmt: skip


def test_crossing_masses_are_the_normal_mass_past_each_marking():
    from scipy.stats import norm

    f = _forecasts([-1.0, 0.5], [1.0, 2.0], ["left", "keep"], [-2.0, 0.0])
    gaps = np.array([[1.5, 2.0], [0.5, 3.0]])
    p = crossing_masses(f, gaps, 3.0).numpy()
    assert p[0, 0] == pytest.approx(norm.cdf(-1.5, -1.0, 1.0))
    assert p[0, 2] == pytest.approx(norm.sf(2.0, -1.0, 1.0))
    assert p[1, 0] == pytest.approx(norm.cdf(-0.5, 0.5, 2.0))
    assert np.allclose(p.sum(1), 1.0)
    assert intent_outcomes(f, 3.0).tolist() == [0, 1]  # left within 3 s; a keep


def test_calibrated_probabilities_have_a_small_ece_and_overconfident_ones_do_not():
    g = np.random.default_rng(0)
    n = 20000
    p = g.dirichlet([1.0, 4.0, 1.0], size=n)
    y = np.array([g.choice(3, p=row) for row in p])
    good = intent_calibration(p, y)
    assert good["ece_mean"] < 0.02
    sharp = p**3 / (p**3).sum(1, keepdims=True)  # the same ranking, too sure
    bad = intent_calibration(sharp, y)
    assert bad["ece_mean"] > 0.05
    rows = good["reliability"]["left"]
    assert sum(r["n"] for r in rows) == n
