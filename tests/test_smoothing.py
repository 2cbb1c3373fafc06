"""The causal Kalman filter of the real-data readers (``arnp_pyro/data/smoothing.py``):
checked against the maintained implementation (pykalman), causal (a measurement after an
instant moves nothing at or before it; the smoother, a mutant, fails), batched like one by
one, and its noise fit recovering the noise of data drawn from the model."""

from __future__ import annotations

import numpy as np
import pytest

from arnp_pyro.data.smoothing import KalmanNoise, filter_tracks, fit_noise, transition

pykalman = pytest.importorskip("pykalman")

NOISE = KalmanNoise(q=0.5, r_p=0.1, r_v=0.3, a0=1.0)
DT = 0.2


def _draw(rng, n, noise=NOISE, dt=DT):
    """A track of ``n`` instants drawn from the model: measurements [n, 2]."""
    F, Q = transition(dt, noise.q)
    s = np.array([0.0, 15.0, rng.normal(0, noise.a0)])
    out = []
    for _ in range(n):
        z = s[:2] + rng.normal(0, [noise.r_p, noise.r_v])
        out.append(z)
        s = F @ s + rng.multivariate_normal(np.zeros(3), Q)
    return np.array(out)


def _pykalman(z, noise=NOISE, dt=DT):
    F, Q = transition(dt, noise.q)
    return pykalman.KalmanFilter(
        transition_matrices=F,
        observation_matrices=np.eye(2, 3),
        transition_covariance=Q,
        observation_covariance=np.diag([noise.r_p**2, noise.r_v**2]),
        initial_state_mean=np.r_[z[0], 0.0],
        initial_state_covariance=np.diag([noise.r_p**2, noise.r_v**2, noise.a0**2]),
    )


def test_the_filter_is_pykalmans():
    z = _draw(np.random.default_rng(0), 80)
    (means,), ll = filter_tracks([z], DT, NOISE)
    kf = _pykalman(z)
    ref, _ = kf.filter(z)
    assert np.allclose(means, ref, atol=1e-9)
    assert ll == pytest.approx(kf.loglikelihood(z), abs=1e-6)


def _smoothed(series, dt, noise):
    """A mutant: the Rauch-Tung-Striebel smoother, which reads the later measurements."""
    return [_pykalman(z, noise, dt).smooth(z)[0] for z in series], 0.0


@pytest.mark.parametrize("fn", [filter_tracks, _smoothed])
def test_a_measurement_after_an_instant_moves_nothing_at_or_before_it(fn):
    rng = np.random.default_rng(1)
    z = _draw(rng, 60)
    z2 = z.copy()
    z2[31:] += rng.normal(0, 2.0, size=z2[31:].shape)  # another future after instant 30
    (a,), _ = fn([z], DT, NOISE)
    (b,), _ = fn([z2], DT, NOISE)
    if fn is _smoothed:
        assert not np.allclose(a[:31], b[:31])  # the mutant does read the future
        return
    assert np.array_equal(a[:31], b[:31])
    assert not np.allclose(a[31:], b[31:])


def test_tracks_of_any_length_filter_together_as_one_by_one():
    rng = np.random.default_rng(2)
    series = [_draw(rng, n) for n in (5, 40, 17)]
    together, ll = filter_tracks(series, DT, NOISE)
    alone = [filter_tracks([s], DT, NOISE) for s in series]
    for t, (a, _) in zip(together, alone, strict=True):
        assert np.allclose(t, a[0], atol=1e-12)
    assert ll == pytest.approx(sum(la for _, la in alone))


def test_the_noise_fit_recovers_the_noise_of_the_model():
    rng = np.random.default_rng(3)
    series = [_draw(rng, 100) for _ in range(40)]
    fit = fit_noise(series, DT)
    assert fit.q == pytest.approx(NOISE.q, rel=0.3)
    assert fit.r_p == pytest.approx(NOISE.r_p, rel=0.15)
    assert fit.r_v == pytest.approx(NOISE.r_v, rel=0.15)
