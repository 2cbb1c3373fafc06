"""RKHS: non-parametric regression in a reproducing kernel Hilbert space (after Dong et al.).

From interaction features of a task (the frame features at t0: neighbours' positions and
velocities relative to the ego at t0; the ego's offsets over the last second; and the
neighbours' states at 1, 2, 3 and 4 s ahead where the protocol allows them) to the ego offsets
at *every* target frame, with a Gaussian (RBF) kernel. The solution is the Gaussian-process
posterior (kernel ridge regression with its predictive variance): with the kernel normalised to
k(x, x) = 1 and the regulariser lambda the noise-to-signal ratio,

    mean(x) = k_x^T (K + lambda I)^-1 Y,
    var_j(x) = a_j^2 (1 + lambda - k_x^T (K + lambda I)^-1 k_x),

with the per-output amplitude a_j^2 at its maximum-likelihood value, then multiplied by the
factor that maximises the likelihood of held-out training scenarios. Above ``max_exact``
training tasks the subset-of-regressors (Nystrom) approximation with ``max_exact`` inducing
points is used. As for every learned model, the regression target is the deviation from the
constant-velocity extrapolation of the context (``mean_function='cv'``). The lengthscale (a
multiple of the median pairwise distance) and lambda are chosen on held-out training scenarios.
The grid widens while its best candidate lies on an edge (:meth:`RKHSRegressor._search`), within
``lengthscale_bounds`` and ``lambda_bounds``; where those are not given, within
:data:`WIDE_BOUNDS` once at least ``wide_from_held_out`` training scenarios are held out (e.g.
10). By default it does not widen: on the learning curve's causal tasks a widened search was
worse in three of four runs on one to five held-out scenarios and better in all five on ten to
sixty, but on the paper protocol it chose worse on 22 and on 66-68 held-out scenarios (test RMSE
at 3 s higher in all four runs; docs/log/results-history.md, "The wide search's threshold").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ._regression import FeatureRegressor

__all__ = ["WIDE_BOUNDS", "RKHSConfig", "RKHSRegressor"]

#: the search's bounds (lengthscale factors, lambdas) from ``wide_from_held_out`` held-out
#: scenarios on, where none are given
WIDE_BOUNDS = ((1 / 16, 16.0), (1e-6, 1e3))


@dataclass
class RKHSConfig:
    y_dim: int = 2
    # the grid of the held-out search; it widens (lengthscale x2 or /2, lambda x10 or /10)
    # while the best candidate lies on its edge, within the bounds. None: WIDE_BOUNDS from
    # wide_from_held_out held-out training scenarios on (e.g. 10), the grid's own range (no
    # widening) below it, or always where wide_from_held_out is None (search_bounds)
    lengthscale_factors: tuple = (0.5, 1.0, 2.0)
    lambdas: tuple = (1e-3, 1e-2, 1e-1, 1.0)
    lengthscale_bounds: tuple | None = None
    lambda_bounds: tuple | None = None
    wide_from_held_out: int | None = None
    max_exact: int = 1500
    # a bound on the fit's time, not a choice of model: at 1500 inducing points the held-out
    # numbers stop moving by 60 000 tasks (docs/log/results-history.md, "RKHS given the data")
    max_train_tasks: int = 60000
    future_leads_s: tuple = (1.0, 2.0, 3.0, 4.0)
    history_s: float = 1.0
    seed: int = 0
    mean_function: str = "cv"  # regress the deviation from the context's CV extrapolation

    def __post_init__(self):
        self.lengthscale_factors = tuple(self.lengthscale_factors)
        self.lambdas = tuple(self.lambdas)
        for name in ("lengthscale_factors", "lambdas"):
            if not getattr(self, name) or min(getattr(self, name)) <= 0:
                raise ValueError(f"RKHSConfig.{name} must be positive, got {getattr(self, name)}")
        for name, grid in (("lengthscale_bounds", self.lengthscale_factors),
                           ("lambda_bounds", self.lambdas)):  # fmt: skip
            b = getattr(self, name)
            if b is None:
                continue
            b = tuple(float(v) for v in b)
            if len(b) != 2 or not 0 < b[0] <= min(grid) or b[1] < max(grid):
                raise ValueError(f"RKHSConfig.{name} must be (lo, hi) around the grid {grid}, "
                                 f"got {getattr(self, name)}")  # fmt: skip
            setattr(self, name, b)
        w = self.wide_from_held_out
        if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 1):
            raise ValueError(f"RKHSConfig.wide_from_held_out must be an integer >= 1 or None, "
                             f"got {w!r}")  # fmt: skip
        self.future_leads_s = tuple(self.future_leads_s)

    def search_bounds(self, n_held: int) -> tuple:
        """(lengthscale bounds, lambda bounds) of the search on ``n_held`` held-out training
        scenarios: those given, else :data:`WIDE_BOUNDS` from ``wide_from_held_out`` on (each
        at least as wide as the grid), else the grid's own range."""
        wide = self.wide_from_held_out is not None and n_held >= self.wide_from_held_out
        given = (self.lengthscale_bounds, self.lambda_bounds)
        grids = (self.lengthscale_factors, self.lambdas)
        out = []
        for b, grid, w in zip(given, grids, WIDE_BOUNDS, strict=True):
            lo, hi = min(grid), max(grid)
            out.append(b if b is not None else (min(w[0], lo), max(w[1], hi)) if wide else (lo, hi))
        return tuple(out)


def _rbf(a, b, ls):
    return torch.exp(-0.5 * torch.cdist(a / ls, b / ls).pow(2))


class RKHSRegressor(FeatureRegressor):
    name = "rkhs"
    config_cls = RKHSConfig

    def __init__(self, config: RKHSConfig | None = None, **kwargs):
        super().__init__(config or RKHSConfig(**kwargs))

    # -- features -------------------------------------------------------------------------
    def features(self, batch) -> torch.Tensor:
        """Interaction features of each task [B, p] (normalised batch)."""
        c = self.config
        dt = float(batch.lead[0, 0]) if batch.lead.numel() else 0.1
        now = batch.xc[:, -1, -1, :]  # [B, F] frame features at t0
        k = int(round(c.history_s / dt))
        idx = [batch.yc.shape[1] - 1 - j for j in (k, k // 2) if batch.yc.shape[1] - 1 - j >= 0]
        hist = batch.yc[:, idx].flatten(1) * batch.mask_c[:, idx].repeat_interleave(
            batch.yc.shape[-1], 1
        )  # [B, 2*len(idx)]
        parts = [now, hist]
        for lead in c.future_leads_s:
            j = int(round(lead / dt)) - 1
            if j < batch.xt.shape[1]:
                parts.append(batch.xt[:, j, -1, :-1])  # [B, F-1] (time feature left out)
        return torch.cat(parts, -1).double()

    # -- closed-form fit --------------------------------------------------------------------
    @staticmethod
    def _grams(X, Y, ls, Z=None, chunk: int = 4096) -> dict:
        """The kernel products that do not depend on lambda: K [n, n] (exact), or with inducing
        points Z [m, p] (subset of regressors) Kzz [m, m], Kzn Kzn^T [m, m], Kzn Y [m, o] and
        the outputs' sums of squares [o], summed over ``chunk`` tasks at a time so that no
        [m, n] matrix is held."""
        if Z is None:
            return {"X": X, "Y": Y, "K": _rbf(X, X, ls)}
        m, o = len(Z), Y.shape[1]
        KK, KY = X.new_zeros(m, m), X.new_zeros(m, o)
        for i in range(0, len(X), chunk):
            Kc = _rbf(Z, X[i : i + chunk], ls)  # [m, c]
            KK += Kc @ Kc.T
            KY += Kc @ Y[i : i + chunk]
        return {"Z": Z, "Kzz": _rbf(Z, Z, ls), "KK": KK, "KY": KY, "YY": Y.pow(2).sum(0),
                "n": len(X)}  # fmt: skip

    @staticmethod
    def _solve_grams(gr: dict, lam) -> dict:
        if "K" in gr:  # exact
            X, Y = gr["X"], gr["Y"]
            L = torch.linalg.cholesky(gr["K"] + lam * torch.eye(len(X), dtype=X.dtype))
            alpha = torch.cholesky_solve(Y, L)  # [n, o]
            amp2 = (Y * alpha).sum(0) / len(X)  # [o] ML amplitude
            return {"Z": X, "L": L, "alpha": alpha, "amp2": amp2, "exact": torch.tensor(1)}
        Z, KK, KY = gr["Z"], gr["KK"], gr["KY"]
        A = KK + lam * gr["Kzz"] + 1e-8 * torch.eye(len(Z), dtype=Z.dtype)
        L = torch.linalg.cholesky(A)
        alpha = torch.cholesky_solve(KY, L)  # [m, o]
        # |Y - Kzn^T alpha|^2 per output, from the sums alone
        sq = gr["YY"] - 2 * (alpha * KY).sum(0) + (alpha * (KK @ alpha)).sum(0)  # [o]
        amp2 = (sq.clamp_min(0) / gr["n"] / lam).clamp_min(1e-8)  # noise = amp2 * lam
        return {"Z": Z, "L": L, "alpha": alpha, "amp2": amp2, "exact": torch.tensor(0)}

    def _solve(self, X, Y, ls, lam, Z=None):
        return self._solve_grams(self._grams(X, Y, ls, Z), lam)

    @staticmethod
    def _predict(Xs, st, ls, lam, Ks=None):
        """Mean and variance at Xs [b, p]; ``Ks`` [b, m], the kernel against the state's
        points, when already computed."""
        Ks = _rbf(Xs, st["Z"], ls) if Ks is None else Ks  # [b, m]
        mean = Ks @ st["alpha"]  # [b, o]
        # k^T A^-1 k = |L^-1 k|^2 with A = L L^T: one triangular solve, not two
        w = torch.linalg.solve_triangular(st["L"], Ks.T, upper=False)  # [m, b]
        q = w.pow(2).sum(0)  # [b]
        if int(st["exact"]):
            var = st["amp2"] * (1 + lam - q)[:, None]
        else:  # subset of regressors: var = noise * (1 + k^T A^-1 k)
            var = st["amp2"] * lam * (1 + q)[:, None]
        return mean, var.clamp_min(1e-10)

    def _fit(self, X, Y, ho, g, n_held: int = 0) -> dict:
        """The lengthscale and lambda with the best held-out likelihood (``n_held`` held-out
        scenarios, whose count sets the search's bounds), then the posterior on every training
        task."""
        sub = torch.randperm(len(X), generator=g)[: min(len(X), 2000)]
        med = torch.cdist(X[sub[:500]], X[sub[:500]]).median().clamp_min(1e-6)
        train, check = (~ho, ho) if ho.any() else (ho | True, ho | True)
        Z = self._inducing(X[train], g)
        scores = self._search(X[train], Y[train], X[check], Y[check], med, Z, n_held)
        _, ls, lam, cj = min(scores, key=lambda r: r[0])  # the first of equal ones
        state = self._solve(X, Y, torch.tensor(ls, dtype=X.dtype), lam, self._inducing(X, g))
        state["amp2"] = state["amp2"] * cj
        state["ls"] = torch.tensor(ls, dtype=X.dtype)
        state["lam"] = torch.tensor(lam, dtype=X.dtype)
        state["candidates"] = torch.tensor(len(scores))  # how far the search went
        return state

    def _search(self, Xtr, Ytr, Xck, Yck, med, Z, n_held: int = 0) -> list[tuple]:
        """:meth:`_candidate_scores` over the config's grid, widened while the best candidate
        lies on its edge: a lengthscale factor x2 past the largest (/2 past the smallest), a
        lambda /10 past the smallest (x10 past the largest), within the config's bounds for
        ``n_held`` held-out scenarios (:meth:`RKHSConfig.search_bounds`; a grid of one value is
        not widened). Every candidate is scored once, each lengthscale's kernel products
        computed once."""
        c = self.config
        factors, lams = sorted(c.lengthscale_factors), sorted(c.lambdas)
        (f_lo, f_hi), (l_lo, l_hi) = c.search_bounds(n_held)
        scored, grams = {}, {}
        while True:
            for f in factors:
                todo = [lam for lam in lams if (f, lam) not in scored]
                if todo:
                    got = self._candidate_scores(Xtr, Ytr, Xck, Yck, med, Z, (f,), todo, grams)
                    scored.update({(f, lam): r for lam, r in zip(todo, got, strict=True)})
            (fb, lb), _ = min(scored.items(), key=lambda kv: kv[1][0])
            wider = False  # a grid of one value is a choice, not a range: it stays
            if len(factors) > 1 and fb == factors[-1] and fb * 2 <= f_hi:
                factors, wider = [*factors, fb * 2], True
            elif len(factors) > 1 and fb == factors[0] and fb / 2 >= f_lo:
                factors, wider = [fb / 2, *factors], True
            if len(lams) > 1 and lb == lams[0] and lb / 10 >= l_lo:
                lams, wider = [lb / 10, *lams], True
            elif len(lams) > 1 and lb == lams[-1] and lb * 10 <= l_hi:
                lams, wider = [*lams, lb * 10], True
            if not wider:
                return list(scored.values())

    def _candidate_scores(self, Xtr, Ytr, Xck, Yck, med, Z, factors, lambdas,
                          grams: dict | None = None) -> list[tuple]:  # fmt: skip
        """(held-out NLL, lengthscale, lambda, per-output variance factor) of every candidate
        (each lengthscale factor of ``factors`` with each of ``lambdas``), each fitted on the
        same training tasks with the same inducing points Z; the kernel products are computed
        once per lengthscale (kept in ``grams``, by factor, where given). A candidate whose
        system is not positive definite scores an infinite NLL."""
        out = []
        grams = {} if grams is None else grams
        for f in factors:
            ls = med * f
            if f not in grams:
                grams[f] = self._grams(Xtr, Ytr, ls, Z)
            gr = grams[f]
            Ks = _rbf(Xck, Xtr if Z is None else Z, ls)  # [b, m]
            for lam in lambdas:
                try:
                    st = self._solve_grams(gr, lam)
                except torch.linalg.LinAlgError:
                    out.append((float("inf"), float(ls), lam, torch.ones(Ytr.shape[1])))
                    continue
                mean, var = self._predict(Xck, st, ls, lam, Ks)
                # per-output variance factor at its held-out maximum-likelihood value
                cj = ((Yck - mean) ** 2 / var).mean(0).clamp_min(1e-6)  # [o]
                v = var * cj
                nll = float((0.5 * ((Yck - mean) ** 2 / v + v.log())).mean())
                out.append((nll, float(ls), lam, cj))
        return out

    def _predict_state(self, Xs, st):
        return self._predict(Xs, st, st["ls"], float(st["lam"]))

    def _inducing(self, X, g):
        """None (the exact solution) up to ``max_exact`` tasks, else that many of them drawn."""
        m = self.config.max_exact
        return None if len(X) <= m else X[torch.randperm(len(X), generator=g)[:m]]
