"""BLR: Bayesian linear regression, the linear floor every learned model must beat.

From the ego's velocities over the last ``history_s`` of the context (every ``every_s``; both
axes) and, where the data have them, the frame features at t0 (the neighbours' positions and
velocities relative to the ego), to the ego offsets at every target frame. Conjugate Gaussian
model with a bias, one weight vector per output (target frame and axis) and a shared prior
precision ratio lambda = sigma_j^2 / tau^2:

    w_j | Y ~ N(m_j, sigma_j^2 A^-1),   A = X^T X + lambda I,   m_j = A^-1 X^T y_j,
    y_j(x) | Y ~ N(x^T m_j, sigma_j^2 (1 + x^T A^-1 x)),

with sigma_j^2 the posterior-mean residual variance and lambda chosen by the held-out likelihood
of 20 % of the training scenarios. As for every learned model the regression target is the
deviation from the constant-velocity extrapolation of the context (``mean_function='cv'``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from arnp_pyro.data.tasks import FEATURE_NAMES

from ._regression import FeatureRegressor

__all__ = ["BLRConfig", "BayesianLinearRegression"]

_EGO_V = [FEATURE_NAMES.index("ego_vx"), FEATURE_NAMES.index("ego_vy")]


@dataclass
class BLRConfig:
    y_dim: int = 2
    history_s: float = 3.0
    every_s: float = 0.5
    neighbours: bool = True  # the frame features at t0 too (zero where a data set has none)
    lambdas: tuple = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
    max_train_tasks: int = 20000
    seed: int = 0
    mean_function: str = "cv"

    def __post_init__(self):
        self.lambdas = tuple(self.lambdas)
        if self.mean_function not in ("cv", "zero"):
            raise ValueError(f"mean_function must be 'cv' or 'zero', got {self.mean_function!r}")
        if not self.lambdas or min(self.lambdas) <= 0:
            raise ValueError(f"lambdas must be positive, got {self.lambdas}")


class BayesianLinearRegression(FeatureRegressor):
    name = "blr"
    config_cls = BLRConfig

    def __init__(self, config: BLRConfig | None = None, **kwargs):
        super().__init__(config or BLRConfig(**kwargs))

    def features(self, batch) -> torch.Tensor:
        """[B, p]: bias, ego velocities over the history (0 where padded), frame features at t0."""
        c = self.config
        dt = float(batch.lead[0, 0]) if batch.lead.numel() else 0.1
        step = max(1, int(round(c.every_s / dt)))
        n = int(round(c.history_s / dt))
        Nc = batch.xc.shape[1]
        idx = [Nc - 1 - j for j in range(0, n + 1, step) if Nc - 1 - j >= 0]
        v = batch.xc[:, idx, -1][..., _EGO_V]  # [B, k, 2] normalised ego velocities
        v = v * batch.mask_c[:, idx, None].to(v.dtype)
        parts = [torch.ones_like(v[:, 0, :1]), v.flatten(1)]
        if c.neighbours:
            parts.append(batch.xc[:, -1, -1, :-1] * batch.mask_c[:, -1:].to(v.dtype))  # [B, F-1]
        return torch.cat(parts, -1).double()

    @staticmethod
    def _solve(X, Y, lam) -> dict:
        A = X.T @ X + lam * torch.eye(X.shape[1], dtype=X.dtype)
        L = torch.linalg.cholesky(A)
        W = torch.cholesky_solve(X.T @ Y, L)  # [p, o] posterior means
        H = torch.cholesky_solve(X.T, L)  # [p, n]
        dof = max(1.0, len(X) - float((X * H.T).sum()))  # n minus the effective parameters
        sigma2 = ((Y - X @ W).pow(2).sum(0) / dof).clamp_min(1e-10)  # [o]
        return {"W": W, "L": L, "sigma2": sigma2, "lam": torch.tensor(lam, dtype=X.dtype)}

    def _predict_state(self, Xs, st):
        mean = Xs @ st["W"]  # [b, o]
        q = (Xs * torch.cholesky_solve(Xs.T, st["L"]).T).sum(-1)  # [b] x^T A^-1 x
        return mean, st["sigma2"] * (1 + q)[:, None]

    def _fit(self, X, Y, ho, g, n_held: int = 0) -> dict:
        """lambda by the held-out likelihood, then the posterior on every training task."""
        train, check = (~ho, ho) if ho.any() else (ho | True, ho | True)
        best = None
        for lam in self.config.lambdas:
            mean, var = self._predict_state(X[check], self._solve(X[train], Y[train], lam))
            nll = float((0.5 * ((Y[check] - mean) ** 2 / var + var.log())).mean())
            if best is None or nll < best[0]:
                best = (nll, lam)
        return self._solve(X, Y, best[1])
