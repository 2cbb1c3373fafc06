"""Intent at t0 = -2 s: exact side masses of a Gaussian mixture, the outcome bookkeeping, and the
blind-model floor."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import Normal

from arnp_pyro.inference.evaluate import Forecasts
from arnp_pyro.inference.intent import intent_samples, intent_summary, side_masses


def _forecasts(lat_loc, lat_scale, kinds, t0s):
    """S = 2 components, 4 target frames at 1..4 s; lateral loc/scale given per forecast [S, B]."""
    S, B = lat_loc.shape
    loc = torch.zeros(S, B, 4, 2)
    scale = torch.ones(S, B, 4, 2)
    loc[:, :, 2, 0], scale[:, :, 2, 0] = lat_loc, lat_scale  # the frame 3 s ahead
    lead = torch.arange(1.0, 5.0).expand(B, 4)
    return Forecasts(
        loc, scale, loc.clone(), torch.zeros(B, 4, 2), torch.ones(B, 4, dtype=torch.bool), lead,
        [f"s{i}" for i in range(B)], torch.tensor(t0s), ["crossing"] * B, list(kinds),
    )  # fmt: skip


def test_side_masses_are_the_exact_mixture_probabilities():
    loc = torch.tensor([[-2.0, 0.0], [-1.0, 3.0]])  # [S=2, B=2]
    scale = torch.tensor([[0.5, 1.0], [1.5, 0.3]])
    m = side_masses(_forecasts(loc, scale, ["left", "right"], [-2.0, -2.0]), 3.0, 0.5)
    for b in range(2):
        d = Normal(loc[:, b], scale[:, b])
        left = float(d.cdf(torch.tensor(-0.5)).mean())
        right = float((1 - d.cdf(torch.tensor(0.5))).mean())
        assert m[b].tolist() == pytest.approx([left, 1 - left - right, right], abs=1e-6)
    assert torch.allclose(m.sum(1), torch.ones(2))
    with pytest.raises(ValueError, match="no target frame 6"):
        side_masses(_forecasts(loc, scale, ["left", "right"], [-2.0, -2.0]), 6.0)


def test_summary_uses_only_t0_and_balances_the_outcomes():
    kinds = ["left", "right", "keep", "keep", "keep", "left"]
    t0s = [-2.0, -2.0, -2.0, -2.0, -2.0, -3.0]  # the last one is not at t0 = -2 s
    sure = torch.tensor([-3.0, 3.0, 0.0, 0.0, 0.0, 3.0]).expand(2, 6)  # always the truth ...
    sure = sure.clone()
    sure[:, 5] = 3.0  # ... but the forecast at -3 s says right for a left change
    s = intent_summary(_forecasts(sure, torch.full((2, 6), 0.05), kinds, t0s))
    assert s["n"] == {"left": 1, "keep": 3, "right": 1}
    assert s["mass_correct"] == pytest.approx(1.0) and s["accuracy"] == pytest.approx(1.0)
    blind = intent_summary(_forecasts(torch.zeros(2, 6), torch.full((2, 6), 0.05), kinds, t0s))
    assert blind["by_outcome"] == pytest.approx({"left": 0.0, "keep": 1.0, "right": 0.0})
    assert blind["mass_correct"] == pytest.approx(1 / 3)  # not the 3/5 share of keeping
    assert blind["accuracy"] == pytest.approx(3 / 5)
    none = intent_summary(_forecasts(sure, torch.ones(2, 6), kinds, [0.0] * 6))
    assert none["mass_correct"] is None and none["n"] == {}


def test_samples_follow_the_outcome_of_each_forecast():
    loc = torch.tensor([[-3.0, 3.0]]).expand(2, 2)
    d = intent_samples(_forecasts(loc, torch.full((2, 2), 0.1), ["left", "right"], [-2.0, -2.0]),
                       n=300)  # fmt: skip
    assert set(d) == {"left", "right"} and len(d["left"]) == 300
    assert abs(d["left"].mean() + 3.0) < 0.05 and abs(d["right"].mean() - 3.0) < 0.05
