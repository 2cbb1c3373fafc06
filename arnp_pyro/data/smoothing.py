"""Causal smoothing of recorded positions and velocities: a Kalman filter, never a smoother.

Each axis of each track is filtered on its own with a constant-acceleration model (state
``[p, v, a]``, white-noise jerk of spectral density ``q``) from measurements of its position
and velocity (noise sd ``r_p``, ``r_v``) at the recorded instants. The estimate at an instant
uses the measurements up to it and none after, so the task builder's cut between history and
future stays honest (``tests/test_smoothing.py`` checks it against a mutant that smooths).

The filter is written here, vectorised over tracks (a loop over time only), because the
maintained implementation, ``pykalman``, loops over time in Python per track: about 200 us a
step, 80 s for MONA's 46 files against well under a second here. ``tests/test_smoothing.py``
checks that the two agree, mean and log-likelihood, to 1e-9. The noise levels are fitted by
maximum likelihood of the measurements (the filter's innovations; :func:`fit_noise`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["KalmanNoise", "transition", "filter_tracks", "fit_noise"]


@dataclass(frozen=True)
class KalmanNoise:
    """Noise of one axis: jerk spectral density ``q`` (m^2/s^5), measurement sd of the
    position ``r_p`` (m) and of the velocity ``r_v`` (m/s), and the prior sd of the first
    acceleration ``a0`` (m/s^2)."""

    q: float
    r_p: float
    r_v: float
    a0: float = 1.0

    def as_dict(self) -> dict:
        return asdict(self)


def transition(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """``F`` [3, 3] and ``Q`` [3, 3] of the constant-acceleration model over ``dt`` seconds
    (white-noise jerk, discretised exactly)."""
    F = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = q * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    return F, Q


def _pad(series: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Measurements ``[N, T, 2]`` (zeros past a track's end) and the mask ``[N, T]``."""
    n_max = max(len(s) for s in series)
    z = np.zeros((len(series), n_max, 2))
    mask = np.zeros((len(series), n_max), bool)
    for i, s in enumerate(series):
        z[i, : len(s)] = s
        mask[i, : len(s)] = True
    return z, mask


def filter_tracks(
    series: list[np.ndarray], dt: float, noise: KalmanNoise
) -> tuple[list[np.ndarray], float]:
    """Filtered states of several tracks of one axis.

    ``series``: per track, its measurements ``[n, 2]`` (position, velocity) at instants ``dt``
    apart. Returns per track the filtered means ``[n, 3]`` (position, velocity, acceleration:
    each from that instant's measurement and the earlier ones only) and the log-likelihood of
    all the measurements (nats, the sum of the innovations' Gaussian log-densities).
    """
    if not series:
        return [], 0.0
    z, mask = _pad(series)  # [N, T, 2], [N, T]
    F, Q = transition(dt, noise.q)
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    R = np.diag([noise.r_p**2, noise.r_v**2])
    n = len(series)
    m = np.zeros((n, 3))  # [N, 3]
    m[:, :2] = z[:, 0]
    P = np.broadcast_to(np.diag([noise.r_p**2, noise.r_v**2, noise.a0**2]), (n, 3, 3)).copy()
    out = np.zeros((n, z.shape[1], 3))
    loglik = 0.0
    for k in range(z.shape[1]):
        if k > 0:  # predict: s_k = F s_{k-1} + w
            m = m @ F.T
            P = F @ P @ F.T + Q
        S = H @ P @ H.T + R  # [N, 2, 2] innovation covariance
        e = z[:, k] - m @ H.T  # [N, 2] innovation
        Si = np.linalg.inv(S)
        K = P @ H.T @ Si  # [N, 3, 2] gain
        on = mask[:, k]
        m_new = m + np.einsum("nij,nj->ni", K, e)
        P_new = P - K @ H @ P
        m = np.where(on[:, None], m_new, m)
        P = np.where(on[:, None, None], P_new, P)
        out[:, k] = m
        quad = np.einsum("ni,nij,nj->n", e, Si, e)
        logdet = np.log(np.linalg.det(S))
        loglik += float(np.sum((-0.5 * (quad + logdet) - np.log(2 * np.pi))[on]))
    return [out[i, : len(s)] for i, s in enumerate(series)], loglik


def fit_noise(series: list[np.ndarray], dt: float, a0: float = 1.0) -> KalmanNoise:
    """The noise of one axis that maximises the measurements' likelihood under the filter
    (:func:`filter_tracks`), over ``q`` (1e-4..1e4), ``r_p`` and ``r_v`` (1e-3..10) on a log
    scale (Nelder-Mead)."""
    from scipy.optimize import minimize

    def nll(theta):
        q, rp, rv = np.exp(theta)
        return -filter_tracks(series, dt, KalmanNoise(q, rp, rv, a0))[1]

    bounds = np.log([(1e-4, 1e4), (1e-3, 10.0), (1e-3, 10.0)])
    res = minimize(nll, np.log([1.0, 0.1, 0.3]), method="Nelder-Mead", bounds=bounds,
                   options={"xatol": 1e-3, "fatol": 1e-3, "maxiter": 400})  # fmt: skip
    q, rp, rv = np.exp(res.x)
    return KalmanNoise(float(q), float(rp), float(rv), a0)
