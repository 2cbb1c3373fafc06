"""Metrics and calibration diagnostics against known answers."""

import math

import numpy as np
import pytest
import torch
from scipy import stats

from arnp_pyro.inference.diagnostics import interval_summary, plot_pit_ecdf, to_datatree
from arnp_pyro.inference.metrics import (
    horizon_metrics,
    mixture_icdf,
    mixture_quantile,
    pit_values,
    quantile_calibration_error,
    trajectory_metrics,
)
from arnp_pyro.inference.recalibration import (
    IsotonicCalibrator,
    apply_variance_scaling,
    fit_variance_scaling,
    pav,
)

B, NT, S = 1500, 40, 32


def _gaussian_case(sd_truth=1.0, sd_pred=1.0, bias=0.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    mu = torch.randn(B, NT, 2, generator=g) * 3  # [B, Nt, d] the predictive means
    y = mu + sd_truth * torch.randn(B, NT, 2, generator=g)
    loc = (mu + bias).expand(S, B, NT, 2)  # every component the same Gaussian
    scale = torch.full_like(loc, sd_pred)
    samples = loc + sd_pred * torch.randn(S, B, NT, 2, generator=g)
    mask = torch.ones(B, NT, dtype=torch.bool)
    lead = (torch.arange(1, NT + 1) * 0.1).expand(B, NT)
    return loc, scale, samples, y, mask, lead


def test_calibrated_gaussian_coverage_pit_and_crps():
    loc, scale, samples, y, mask, lead = _gaussian_case()
    m = horizon_metrics(loc, scale, samples, y, mask, lead, (1.0, 4.0))
    for h in (1.0, 4.0):
        r = m[h]
        assert r["n"] == B
        for c in (50, 80, 90, 95):
            assert r[f"coverage_{c}_lateral"] == pytest.approx(c / 100, abs=0.025)
        assert r["qce_lateral"] < 0.03
        # CRPS of N(mu, 1) at y, closed form: E over z of z(2Phi(z)-1) + 2 phi(z) - 1/sqrt(pi)
        z = (y[:, int(h * 10) - 1, 0] - loc[0, :, int(h * 10) - 1, 0]).numpy()
        closed = np.mean(
            z * (2 * stats.norm.cdf(z) - 1) + 2 * stats.norm.pdf(z) - 1 / np.sqrt(np.pi)
        )
        assert r["crps_lateral"] == pytest.approx(closed, rel=0.05)  # from 32 samples
        assert r["nll_lateral"] == pytest.approx(0.5 * math.log(2 * math.pi) + 0.5, abs=0.05)
        assert r["lateral_mean_error"] == pytest.approx(0.0, abs=0.1)
        assert r["sharpness_90_lateral"] == pytest.approx(2 * 1.6449, rel=1e-3)
    # PIT of every point (all horizons, both axes: 120000 independent values) is uniform
    pit = pit_values(loc, scale, y).flatten().numpy()
    assert stats.kstest(pit, "uniform").pvalue > 0.01


@pytest.mark.parametrize("sd_pred, direction", [(2.0, "over"), (0.5, "under")])
def test_over_and_under_dispersion_flagged(sd_pred, direction):
    loc, scale, samples, y, mask, lead = _gaussian_case(sd_pred=sd_pred)
    r = horizon_metrics(loc, scale, samples, y, mask, lead, (2.0,))[2.0]
    if direction == "over":
        assert r["coverage_90_lateral"] > 0.98 and r["coverage_50_lateral"] > 0.7
    else:
        assert r["coverage_90_lateral"] < 0.65 and r["coverage_50_lateral"] < 0.35
    assert r["qce_lateral"] > 0.08
    # variance scaling fitted on one half repairs the other half
    half = B // 2
    f = fit_variance_scaling(loc[:, :half], scale[:, :half], y[:half], mask[:half])
    assert float(f[19, 0]) == pytest.approx(1 / sd_pred, rel=0.1)
    lo, sc = apply_variance_scaling(loc[:, half:], scale[:, half:], f)
    r2 = horizon_metrics(lo, sc, samples[:, half:], y[half:], mask[half:], lead[half:], (2.0,))[2.0]
    assert r2["coverage_90_lateral"] == pytest.approx(0.9, abs=0.03)
    # isotonic recalibration of the PIT values as well
    pit = pit_values(loc[:, :, 19], scale[:, :, 19], y[:, 19])[:, 0].numpy()
    iso = IsotonicCalibrator().fit("k", pit[:half])
    p2 = iso.transform("k", pit[half:])
    assert np.mean(np.abs(p2 - 0.5) <= 0.45) == pytest.approx(0.9, abs=0.03)
    assert quantile_calibration_error(torch.tensor(p2)) < 0.02


def test_bias_shows_in_signed_mean_error():
    loc, scale, samples, y, mask, lead = _gaussian_case(bias=0.7)
    r = horizon_metrics(loc, scale, samples, y, mask, lead, (3.0,))[3.0]
    assert r["lateral_mean_error"] == pytest.approx(0.7, abs=0.05)
    assert r["lateral_error_std"] == pytest.approx(1.0, abs=0.05)
    assert r["lateral_rmse"] == pytest.approx(math.sqrt(1 + 0.49), abs=0.05)


def test_mixture_quantile_and_trajectory_metrics():
    loc = torch.tensor([-1.0, 1.0]).view(2, 1, 1, 1).expand(2, 3, 5, 2)
    scale = torch.full_like(loc, 0.5)
    q = mixture_quantile(loc, scale, 0.5)
    assert torch.allclose(q, torch.zeros_like(q), atol=1e-4)  # symmetric mixture
    # against scipy: one component (its own quantile), and an unequal mixture (the CDF at q)
    from scipy.stats import norm

    g = torch.Generator().manual_seed(0)
    lo_ = torch.randn(8, 50, generator=g) * 3
    sc_ = torch.rand(8, 50, generator=g) + 0.05
    for level in (0.05, 0.5, 0.95):
        one = mixture_quantile(lo_[:1], sc_[:1], level)
        exact = torch.from_numpy(norm.ppf(level, lo_[0].double(), sc_[0].double()))
        assert torch.allclose(one.double(), exact, atol=1e-4, rtol=1e-5)
        m = mixture_quantile(lo_, sc_, level).double()
        cdf = norm.cdf(m.numpy()[None], lo_.double().numpy(), sc_.double().numpy()).mean(0)
        assert np.allclose(cdf, level, atol=1e-5)
    y = torch.zeros(3, 5, 2)
    mask = torch.ones(3, 5, dtype=torch.bool)
    mask[2, 3:] = False
    t = trajectory_metrics(loc, scale, loc + 0.0, y, mask)
    assert t["ade"] == pytest.approx(0.0, abs=1e-6) and t["fde"] == pytest.approx(0.0, abs=1e-6)
    assert t["n_points"] == 13


def _mixtures(spread, seed=0, shape=(6, 5, 2), S=16, K=8):
    """loc/scale [S, *shape] of equal-weight mixtures and levels u [*shape, K] (float64)."""
    g = torch.Generator().manual_seed(seed)
    loc = torch.randn(S, *shape, generator=g, dtype=torch.float64) * spread
    scale = torch.rand(S, *shape, generator=g, dtype=torch.float64) * 0.9 + 0.1
    return loc, scale, torch.rand(*shape, K, generator=g, dtype=torch.float64)


def _scipy_cdf(loc, scale, x):
    """The mixture's CDF at x [..., K] by scipy: loc/scale [S, ...]."""
    return stats.norm.cdf(x.numpy()[None], loc.numpy()[..., None], scale.numpy()[..., None]).mean(0)


def test_mixture_icdf_inverts_the_cdf_against_scipy():
    # one component: its own quantile
    loc, scale, u = _mixtures(3.0, S=1)
    x = mixture_icdf(loc, scale, u)
    exact = stats.norm.ppf(u.numpy(), loc[0].numpy()[..., None], scale[0].numpy()[..., None])
    assert np.allclose(x.numpy(), exact, atol=1e-10, rtol=0)
    # separated components (flat stretches between modes, where unguarded Newton steps cycle:
    # 5e-2 off after 30), with levels at 0 and 1 (clamped to eps: finite); within 30 steps,
    # where halving the bracket alone would need about 50
    loc, scale, u = _mixtures(6.0, seed=1, shape=(60, 5, 2))
    u[0, 0, 0, :2] = torch.tensor([0.0, 1.0], dtype=u.dtype)
    x = mixture_icdf(loc, scale, u, max_iter=30)
    assert torch.isfinite(x).all()
    eps = torch.finfo(u.dtype).eps
    assert np.allclose(_scipy_cdf(loc, scale, x), u.clamp(eps, 1 - eps).numpy(), atol=1e-12)


def test_mixture_icdf_converges_in_newton_steps_and_per_slice():
    # near-Gaussian mixtures (as trained models give): a few Newton steps reach rounding,
    # where 8 halvings of the bracket (or elements wandering off once converged) would not
    loc, scale, u = _mixtures(0.3, seed=2, shape=(40, 10, 2), S=32, K=16)
    x = mixture_icdf(loc, scale, u, max_iter=8)
    assert np.abs(_scipy_cdf(loc, scale, x) - u.numpy()).max() < 1e-12
    # slices of the first batch axis give the same numbers as one piece
    whole = mixture_icdf(loc, scale, u, chunk=1 << 30)
    sliced = mixture_icdf(loc, scale, u, chunk=3 * 32 * 10 * 2 * 16)  # 3 rows a slice: 14
    assert torch.equal(whole, sliced)
    empty = torch.zeros(4, 0, 3, dtype=torch.float64)  # no forecasts: nothing to solve
    assert mixture_icdf(empty, empty + 1, torch.rand(0, 3, 5, dtype=torch.float64)).shape == (
        0,
        3,
        5,
    )


def test_pav_is_the_isotonic_least_squares_fit():
    y = np.array([1.0, 3.0, 2.0, 4.0, 3.0, 3.0, 5.0])
    f = pav(y)
    assert np.all(np.diff(f) >= 0)
    assert np.allclose(f, [1, 2.5, 2.5, 10 / 3, 10 / 3, 10 / 3, 5])


def test_arviz_datatree_and_pit_plot(tmp_path):
    loc, scale, samples, y, mask, lead = _gaussian_case()
    mask = mask.clone()
    mask[:10, 30:] = False  # padded targets are left out of the 4 s variable
    dt = to_datatree(samples[:, :200], y[:200], mask[:200], lead[:200], (1.0, 4.0))
    pp = dt.posterior_predictive
    # axis-major, so that the PIT panels show the lateral ones first (not alternating)
    assert list(pp.data_vars) == ["lateral_1s", "lateral_4s", "longitudinal_1s", "longitudinal_4s"]
    assert pp["lateral_1s"].shape == (1, S, 200) and pp["lateral_4s"].shape == (1, S, 190)
    plot_pit_ecdf(dt, tmp_path / "pit.png", "test")
    assert (tmp_path / "pit.png").stat().st_size > 10_000
    widths = interval_summary(dt, 0.9)
    assert widths["lateral_1s"]["eti_width"] == pytest.approx(2 * 1.6449, rel=0.1)


@pytest.mark.parametrize("horizons", [(1.0, 4.0), (1.0, 2.0, 3.0, 4.0)])
def test_pit_figure_panels_and_labels_do_not_overlap(horizons):
    """The PIT figure's fixed margins leave room for every panel's title, tick labels and axis
    labels (wide tick labels such as -0.100 included): no panel's drawn extent meets another's
    or the title, and all lie inside the figure."""
    import matplotlib.pyplot as plt

    from arnp_pyro.inference.diagnostics import pit_ecdf_plot

    loc, scale, samples, y, mask, lead = _gaussian_case()
    dt = to_datatree(samples[:, :200], y[:200] * 1.3, mask[:200], lead[:200], horizons)
    pc = pit_ecdf_plot(dt, "arnp (causal): PIT Δ-ECDF with 99% envelope", n_simulations=50)
    fig = pc.viz["figure"].item()
    for ax in fig.axes:  # the widest labels the data can give
        ax.set_ylim(-0.4, 0.1)
        ax.set_yticks(
            [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1],
            ["-0.400", "-0.300", "-0.200", "-0.100", "0.000", "0.100"],
        )
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(r) for ax in fig.axes]
    title = fig._suptitle.get_window_extent(r)
    page = fig.bbox
    assert len(boxes) == 2 * len(horizons)
    for i, a in enumerate(boxes):
        assert a.x0 >= page.x0 and a.x1 <= page.x1 and a.y0 >= page.y0 and a.y1 <= page.y1
        assert not a.overlaps(title)
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    plt.close("all")


def _mixture_case(n_tasks=400, S=16, narrow=1.0, seed=0):
    """S Gaussian components per point; the truth drawn from that same mixture; the model's
    components ``narrow`` times as wide (1.0: calibrated by construction)."""
    g = torch.Generator().manual_seed(seed)
    loc = torch.randn(S, n_tasks, 40, 2, generator=g) * 0.5
    scale = 0.2 + torch.rand(S, n_tasks, 40, 2, generator=g)
    k = torch.randint(S, (1, n_tasks, 40, 2), generator=g)
    y = (loc.gather(0, k) + scale.gather(0, k) * torch.randn(k.shape, generator=g))[0]
    lead = (torch.arange(1, 41) * 0.1).expand(n_tasks, 40)
    return loc, scale * narrow, y, torch.ones(n_tasks, 40, dtype=torch.bool), lead


def test_pit_figure_envelope_with_mixture_draws():
    """The figures' PIT comes from 1000 draws of the predictive mixture: a calibrated model
    stays inside the 99 % envelope, a model 30 % too narrow leaves it; the S = 16 samples alone
    (the old figures) leave it even for the calibrated model (a sawtooth of 17 steps)."""
    from arnp_pyro.inference import mixture_draws
    from arnp_pyro.inference.diagnostics import pit_envelope_exceedance, to_datatree

    loc, scale, y, mask, lead = _mixture_case()
    dt = to_datatree(mixture_draws(loc, scale, 1000), y, mask, lead, horizons=(1.0, 3.0))
    assert max(pit_envelope_exceedance(dt).values()) == 0.0
    loc, narrow, y, mask, lead = _mixture_case(narrow=0.7)
    dt = to_datatree(mixture_draws(loc, narrow, 1000), y, mask, lead, horizons=(1.0, 3.0))
    assert min(pit_envelope_exceedance(dt).values()) > 0.0  # every panel leaves it
    g = torch.Generator().manual_seed(1)
    k = torch.randint(16, loc.shape, generator=g)
    raw = loc.gather(0, k) + scale.gather(0, k) * torch.randn(loc.shape, generator=g)  # S = 16
    dt = to_datatree(raw, y, mask, lead, horizons=(1.0, 3.0))
    assert max(pit_envelope_exceedance(dt).values()) > 0.0


def test_mixture_draws_match_the_mixture_moments():
    from arnp_pyro.inference import mixture_draws

    loc = torch.tensor([-1.0, 2.0]).view(2, 1, 1, 1).expand(2, 3, 4, 2).contiguous()
    scale = torch.full_like(loc, 0.5)
    d = mixture_draws(loc, scale, 20000, seed=0)  # [n, 3, 4, 2]
    assert d.shape == (20000, 3, 4, 2)
    assert torch.allclose(d.mean(0), torch.full((3, 4, 2), 0.5), atol=0.05)
    assert torch.allclose(d.var(0), torch.full((3, 4, 2), 0.25 + 2.25), atol=0.1)


def _forecasts(err_lat, scenario, seed=0):
    """Forecasts whose predictive mean misses the truth by ``err_lat`` [B] (lateral), 4 s."""
    from arnp_pyro.inference.evaluate import Forecasts

    B = len(err_lat)
    g = torch.Generator().manual_seed(seed)
    y = torch.randn(B, 40, 2, generator=g)
    loc = y.expand(4, B, 40, 2).clone()
    loc[..., 0] += torch.as_tensor(err_lat, dtype=torch.float)[None, :, None]
    lead = (torch.arange(1, 41) * 0.1).expand(B, 40)
    scale = torch.ones_like(loc)
    return Forecasts(loc, scale, loc.clone(), y, torch.ones(B, 40, dtype=torch.bool), lead,
                     list(scenario))  # fmt: skip


def test_paired_bootstrap_interval():
    from arnp_pyro.inference.compare import paired_bootstrap

    scen = [f"s{i // 4}" for i in range(120)]  # 30 scenarios of 4 forecasts
    g = torch.Generator().manual_seed(1)
    small = 0.5 * torch.randn(120, generator=g)
    large = 1.0 * torch.randn(120, generator=g)
    r = paired_bootstrap(_forecasts(small, scen), _forecasts(large, scen), 3.0, seed=0)
    exact = float(small.pow(2).mean().sqrt() - large.pow(2).mean().sqrt())
    assert r["difference"] == pytest.approx(exact, abs=1e-6)
    assert r["ci95"][0] < r["difference"] < r["ci95"][1] < 0  # a is clearly better
    assert r["n_scenarios"] == 30 and r["n_forecasts"] == 120
    same = paired_bootstrap(_forecasts(small, scen), _forecasts(small, scen), 3.0)
    assert same["difference"] == 0 and same["ci95"] == [0.0, 0.0]
    near = paired_bootstrap(_forecasts(small, scen), _forecasts(small * 1.02, scen), 3.0)
    assert (
        near["ci95"][0] < 0 < near["ci95"][1] or near["ci95"][1] < 0
    )  # a 2 % gap, not a sign flip
    with pytest.raises(ValueError, match="not of the same tasks"):
        paired_bootstrap(_forecasts(small, scen), _forecasts(small, scen[::-1]), 3.0)


def test_coverage_bootstrap_resamples_whole_scenarios():
    from arnp_pyro.inference.compare import coverage_bootstrap
    from arnp_pyro.inference.metrics import horizon_metrics

    scen = [f"s{i // 4}" for i in range(120)]  # 30 scenarios of 4 forecasts
    # unit-scale forecasts: 20 scenarios miss by 0 (inside the 90 % interval), 10 by 3 (outside)
    err = torch.tensor([0.0 if i < 80 else 3.0 for i in range(120)])
    f = _forecasts(err, scen)
    r = coverage_bootstrap(f, 3.0, seed=0)
    assert r["coverage"] == pytest.approx(2 / 3)
    assert r["n_scenarios"] == 30 and r["n_forecasts"] == 120
    ref = horizon_metrics(f.loc, f.scale, f.samples, f.y, f.mask, f.lead, (3.0,))[3.0]
    assert r["coverage"] == pytest.approx(ref["coverage_90"])
    lo, hi = r["ci95"]
    assert lo < 2 / 3 < hi
    # a cluster resample: as wide as 30 independent outcomes (+-0.17), not 120 (+-0.08)
    assert hi - lo > 0.25
    assert coverage_bootstrap(f, 3.0, level=0.999)["coverage"] == 1.0  # |3| < 3.29 sd
    # forecasts that do not reach the horizon are left out
    f.mask[80:, 29] = False
    assert coverage_bootstrap(f, 3.0)["ci95"] == [1.0, 1.0]
    assert coverage_bootstrap(f, 9.0) is None
    with pytest.raises(ValueError, match="level"):
        coverage_bootstrap(f, 3.0, level=90)


def test_mixture_of_forecasts_is_the_equal_weight_mixture():
    """Two members, one draw each, N(0, 1) and N(0, 2) of y = 0.7: the mixture's lateral NLL is
    -log(0.5 N(0.7; 0, 1) + 0.5 N(0.7; 0, 2)) (a closed form), not either member's."""
    from arnp_pyro.inference.evaluate import Forecasts, mixture
    from arnp_pyro.inference.metrics import horizon_metrics

    def member(sd):
        loc = torch.zeros(1, 3, 10, 2)
        y = torch.full((3, 10, 2), 0.7)
        lead = (torch.arange(1, 11) * 0.1).expand(3, 10)
        return Forecasts(loc, torch.full_like(loc, sd), loc.clone(), y,
                         torch.ones(3, 10, dtype=torch.bool), lead, ["a", "b", "c"])  # fmt: skip

    a, b = member(1.0), member(2.0)
    m = mixture([a, b])
    assert m.loc.shape == (2, 3, 10, 2)
    nll = horizon_metrics(m.loc, m.scale, m.samples, m.y, m.mask, m.lead, (1.0,))[1.0]
    want = -math.log(0.5 * stats.norm.pdf(0.7, 0, 1) + 0.5 * stats.norm.pdf(0.7, 0, 2))
    assert nll["nll_lateral"] == pytest.approx(want, rel=1e-5)
    other = member(1.0)
    other.scenario = ["a", "b", "x"]
    with pytest.raises(ValueError, match="other tasks"):
        mixture([a, other])
    two = mixture([a, a])
    with pytest.raises(ValueError, match="same number"):
        mixture([a, two])


def test_coverage_scaling_is_the_spread_that_covers_the_level():
    """Predicted N(0, 1) for outcomes drawn from N(0, 2^2): the 90 % interval covers 0.90 once
    the spread is doubled; outcomes from N(0, 0.5^2) need it halved. Masked-out outcomes (here
    far off) do not count, and a level no factor of the grid reaches gets the largest."""
    from arnp_pyro.inference.recalibration import fit_coverage_scaling

    g = torch.Generator().manual_seed(0)
    B, Nt = 4000, 3
    loc, scale = torch.zeros(1, B, Nt, 2), torch.ones(1, B, Nt, 2)
    y = torch.randn(B, Nt, 2, generator=g) * torch.tensor([2.0, 0.5])
    mask = torch.ones(B, Nt, dtype=torch.bool)
    mask[:400] = False
    y[:400] = 50.0
    f = fit_coverage_scaling(loc, scale, y, mask, 0.9)
    assert f.shape == (Nt, 2)
    np.testing.assert_allclose(f[:, 0], 2.0, rtol=0.06)
    np.testing.assert_allclose(f[:, 1], 0.5, rtol=0.06)
    lo, sc = apply_variance_scaling(loc, scale, f)
    inside = ((pit_values(lo, sc, y) - 0.5).abs() <= 0.45)[400:].float().mean((0, 1))
    assert (inside >= 0.9).all() and (inside < 0.92).all(), inside
    wide = torch.randn(B, Nt, 2, generator=g) * 10.0
    np.testing.assert_allclose(fit_coverage_scaling(loc, scale, wide, mask, 0.9), 10.0, rtol=0.06)
    few = torch.zeros(B, Nt, dtype=torch.bool)
    few[:5] = True  # 5 outcomes: the 90 % conformal rank ceil(6 * 0.9) = 6 is past them
    assert torch.isinf(fit_coverage_scaling(loc, scale, y, few, 0.9)).all()
    with pytest.raises(ValueError, match="level"):
        fit_coverage_scaling(loc, scale, y, mask, 1.5)


def _empirical_rule(loc, scale, y, mask, level):
    """A mutant of the conformal rule: the smallest factor covering ``level`` of the n
    calibration outcomes (rank ceil(n level), not ceil((n + 1) level))."""
    from arnp_pyro.inference.recalibration import conformal_scores

    n = int(mask[:, 0].sum())
    ordered = torch.sort(conformal_scores(loc, scale, y, level), dim=0).values
    return ordered[int(np.ceil(n * level)) - 1]


@pytest.mark.parametrize("mutant", [False, True])
def test_conformal_factors_cover_a_new_exchangeable_outcome(mutant):
    """20,000 independent trials (one per target frame), each 10 calibration outcomes and one
    new outcome from N(0, 2^2) under a predicted two-component mixture: the conformal factor's
    90 % interval covers the new outcome with probability ceil(11 * 0.9) / 11 = 0.909, at
    least 0.9 as guaranteed. The empirical rule (9 of 10 covered) gives 9 / 11 = 0.818."""
    from arnp_pyro.inference.recalibration import apply_variance_scaling, fit_coverage_scaling

    g = torch.Generator().manual_seed(1)
    n, R = 10, 20000
    loc = torch.tensor([-0.5, 0.5]).view(2, 1, 1, 1).expand(2, n + 1, R, 1).contiguous()
    scale = torch.ones(2, n + 1, R, 1)
    y = 2.0 * torch.randn(n + 1, R, 1, generator=g)
    mask = torch.ones(n, R, dtype=torch.bool)
    fit = _empirical_rule if mutant else fit_coverage_scaling
    f = fit(loc[:, :n], scale[:, :n], y[:n], mask, 0.9)  # [R, 1]
    lo, sc = apply_variance_scaling(loc[:, n:], scale[:, n:], f)
    covered = ((pit_values(lo, sc, y[n:]) - 0.5).abs() <= 0.45).float().mean().item()
    if mutant:
        assert covered < 0.85
        return
    assert 0.9 - 0.006 <= covered <= 10 / 11 + 0.006, covered
