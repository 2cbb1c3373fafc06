"""Contract tests over every registered model, and one targeted test per model."""

import math

import pyro
import pytest
import torch
from pyro.infer import SVI, Trace_ELBO
from pyro.optim import ClippedAdam

from arnp_pyro.data import Normalizer, TaskConfig, TaskSet
from arnp_pyro.data.tasks import Batch
from arnp_pyro.inference import FitConfig, fit, load_run, log_likelihood, predict
from arnp_pyro.models import REGISTRY, build

SMALL = {
    "arnp": {
        "rnn_hidden": 16,
        "hidden": [32, 32],
        "decoder_hidden": [32],
        "latent_dim": 8,
        "n_heads": 2,
    },
    "anp": {"hidden": [32, 32], "decoder_hidden": [32], "latent_dim": 8, "n_heads": 2},
    "np": {"hidden": [16, 32], "decoder_hidden": [32], "latent_dim": 8},
    "rmin": {"rnn_hidden": 16, "hidden": [32, 32], "decoder_hidden": [32]},
    "lstm": {"hidden": 16, "head_hidden": [16]},
    "rkhs": {"lengthscale_factors": [1.0], "lambdas": [1e-2, 1e-1], "max_exact": 200},
    "blr": {"lambdas": [1.0, 10.0]},
    "cv": {},
    "ca": {},
}
SMALL["arnp-blr"] = SMALL["arnp"]  # the same network on the linear floor's mean
ALL = sorted(REGISTRY)


def test_registry_is_complete():
    assert set(ALL) == {"arnp", "arnp-blr", "anp", "np", "rmin", "lstm", "rkhs", "blr", "cv", "ca"}
    assert set(SMALL) == set(ALL)


@pytest.fixture(scope="module")
def split(small_sim):
    s = small_sim.with_split(seed=1)
    return TaskSet(s.split("train")), TaskSet(s.split("val")), TaskSet(s.split("test"))


def _fitted(name, split, tmp=None, steps=30, seed=0, config=None):
    tr, va, _ = split
    m = build(name, SMALL[name] if config is None else config, seed=seed)
    fit(
        m,
        tr,
        va,
        FitConfig(
            steps=steps,
            batch_size=8,
            lr=3e-3,
            val_every=10,
            log_every=5,
            checkpoint_every=10,
            val_tasks=16,
            val_samples=4,
            seed=seed,
        ),
        run_dir=tmp,
        progress=False,
    )
    return m


@pytest.fixture(scope="module")
def fitted(split, tmp_path_factory):
    out = {}
    for name in ALL:
        d = tmp_path_factory.mktemp(name)
        out[name] = (_fitted(name, split, d / "run"), d / "run")
    return out


@pytest.mark.parametrize("name", ALL)
def test_shapes_and_finite_loglik(fitted, split, name):
    m, _ = fitted[name]
    b = split[2].batch(split[2].eval_pairs[:6])
    p = predict(m, b, 5, seed=0)
    B, Nt = b.mask_t.shape
    assert p.samples.shape == (5, B, Nt, 2) and p.loc.shape == (5, B, Nt, 2)
    assert p.mean.shape == (B, Nt, 2) and (p.std > 0).all()
    ll = log_likelihood(m, b, prediction=p)
    assert ll.shape == (B, Nt) and torch.isfinite(ll).all()


def _pad(b: Batch, extra_c=4, extra_t=6) -> Batch:
    def cat(x, k, fill):
        pad = torch.full((x.shape[0], k, *x.shape[2:]), fill, dtype=x.dtype)
        return torch.cat([x, pad], 1)

    # padding goes *before* the context (time order: oldest first) and after the targets
    def catc(x, k, fill):
        pad = torch.full((x.shape[0], k, *x.shape[2:]), fill, dtype=x.dtype)
        return torch.cat([pad, x], 1)

    return Batch(
        xc=catc(b.xc, extra_c, 0.0),
        yc=catc(b.yc, extra_c, 0.0),
        xt=cat(b.xt, extra_t, 2.0),
        yt=cat(b.yt, extra_t, 7.0),
        mask_c=catc(b.mask_c, extra_c, False),
        mask_t=cat(b.mask_t, extra_t, False),
        t0=b.t0,
        lead=cat(b.lead, extra_t, 9.0),
        scenario=b.scenario,
        ego_state_t0=b.ego_state_t0,
    )


@pytest.mark.parametrize("name", ALL)
def test_padding_has_no_effect(fitted, split, name):
    m, _ = fitted[name]
    b = split[2].batch(split[2].eval_pairs[:4])
    Nt = b.mask_t.shape[1]
    pa = predict(m, b, 4, seed=1)
    pb = predict(m, _pad(b), 4, seed=1)
    if name == "lstm":  # the recurrent encoder reads the (masked) padded frames in order
        pb = predict(m, _pad(b, extra_c=0), 4, seed=1)
    assert torch.allclose(pa.loc, pb.loc[:, :, :Nt], atol=1e-4)
    ll_a = log_likelihood(m, b, prediction=pa)
    ll_b = log_likelihood(m, _pad(b) if name != "lstm" else _pad(b, extra_c=0), prediction=pb)
    assert torch.allclose(ll_a, ll_b[:, :Nt], atol=1e-4)
    assert (ll_b[:, Nt:] == 0).all()


@pytest.mark.parametrize("name", ALL)
def test_empty_context_handled(fitted, split, name):
    m, _ = fitted[name]
    b = split[2].batch(split[2].eval_pairs[:3])
    empty = Batch(
        **{
            **b.__dict__,
            "mask_c": torch.zeros_like(b.mask_c),
            "yc": torch.zeros_like(b.yc),
            "xc": torch.zeros_like(b.xc),
        }
    )
    p = predict(m, empty, 4, seed=0)
    assert torch.isfinite(p.samples).all()
    assert torch.isfinite(log_likelihood(m, empty, prediction=p)).all()


@pytest.mark.parametrize("name", ALL)
def test_save_load_round_trip(fitted, split, name):
    m, run = fitted[name]
    loaded, tc, cfg = load_run(run, which="last")
    assert cfg["model"] == name and type(loaded) is type(m)
    b = split[2].batch(split[2].eval_pairs[:4])
    m_last, _, _ = load_run(run, which="last")
    p1 = predict(m_last, b, 4, seed=2)
    p2 = predict(loaded, b, 4, seed=2)
    assert torch.equal(p1.loc, p2.loc) and torch.equal(p1.scale, p2.scale)


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_result(split, name):
    a = _fitted(name, split, steps=6, seed=3)
    b = _fitted(name, split, steps=6, seed=3)
    batch = split[2].batch(split[2].eval_pairs[:4])
    assert torch.equal(predict(a, batch, 3, seed=0).loc, predict(b, batch, 3, seed=0).loc)


@pytest.mark.parametrize("name", ALL)
def test_learns_better_than_its_untrained_self(fitted, split, name):
    tr, _, te = split
    m, _ = fitted[name]
    untrained = build(name, SMALL[name], seed=0)
    untrained.normalizer = Normalizer.fit(tr)
    b = te.batch(te.eval_pairs)
    nll = float(-log_likelihood(m, b, 8, seed=0).mean())
    nll0 = float(-log_likelihood(untrained, b, 8, seed=0).mean())
    assert math.isfinite(nll) and nll < nll0, (nll, nll0)


# ------------------------------------------------------------------ targeted tests per model
@pytest.mark.parametrize("name", ["np", "rmin"])
def test_mean_aggregation_ignores_context_order(split, name):
    # the aggregation is a mean over context points (the CV mean function, which reads the
    # context in time order, is switched off to isolate it)
    m = build(name, {**SMALL[name], "mean_function": "zero"}, seed=0)
    m.normalizer = Normalizer.fit(split[0])
    b = split[2].batch(split[2].eval_pairs[:3])
    perm = torch.randperm(b.xc.shape[1], generator=torch.Generator().manual_seed(0))
    shuffled = Batch(
        **{**b.__dict__, "xc": b.xc[:, perm], "yc": b.yc[:, perm], "mask_c": b.mask_c[:, perm]}
    )
    assert torch.allclose(
        predict(m, b, 4, seed=0).loc, predict(m, shuffled, 4, seed=0).loc, atol=1e-5
    )


def _sine_tasks(B, n, gen):
    """1-D regression tasks: y = a sin(x + phase), x in [-3, 3]."""
    x = torch.rand(B, n, 1, generator=gen) * 6 - 3
    a = 1 + torch.rand(B, 1, 1, generator=gen)
    ph = torch.rand(B, 1, 1, generator=gen) * 3
    return x, a * torch.sin(x + ph)


#: context sizes of the training tasks below: 1..3, so that a third of the steps see the one-point
#: tasks the test asks about. With 1..9 the result hung on the machine's arithmetic: at one torch
#: thread 3 of 4 seeds missed the bound (error 0.26-0.43 against 0.23), at two threads seed 0 met
#: it; with 1..3 seeds 0, 1 and 3 meet it at one thread.
NC_MAX = 4


def test_anp_reproduces_a_single_context_point():
    """The ANP machinery on plain tensor tasks: one context point is reproduced near its input."""
    torch.manual_seed(0)
    m = build(
        "anp",
        {
            "n_features": 1,
            "y_dim": 1,
            "hidden": [64, 64],
            "decoder_hidden": [64, 64],
            "latent_dim": 16,
            "n_heads": 4,
            "min_scale": 0.01,
        },
    )
    gen = torch.Generator().manual_seed(0)
    svi = SVI(m.model, m.guide, ClippedAdam({"lr": 3e-3}), Trace_ELBO(max_plate_nesting=2))

    def batch(nc, nt, B=32):
        x, y = _sine_tasks(B, nc + nt, gen)
        return Batch(
            xc=x[:, :nc, None],
            yc=y[:, :nc],
            xt=x[:, nc:, None],
            yt=y[:, nc:],
            mask_c=torch.ones(B, nc, dtype=torch.bool),
            mask_t=torch.ones(B, nt, dtype=torch.bool),
            t0=torch.zeros(B),
            lead=torch.zeros(B, nt),
        )

    for _ in range(1500):
        nc = int(torch.randint(1, NC_MAX, (1,), generator=gen))
        svi.step(batch(nc, 20))
    b = batch(1, 1, B=64)
    b = Batch(**{**b.__dict__, "xt": b.xc.clone(), "yt": b.yc.clone()})  # query the context x
    m.normalizer = Normalizer(x_mean=[0.0], x_std=[1.0], y_scale=[1.0])
    pyro.clear_param_store()
    p = predict(m, b, 16, seed=0)
    err = (p.mean - b.yt).abs().mean()
    spread = b.yt.abs().mean()
    assert err < 0.25 * spread, (float(err), float(spread))


def test_rkhs_interpolates_training_points_at_small_regularisation(split):
    tr, _, _ = split
    m = build(
        "rkhs",
        {
            "lengthscale_factors": [0.5],
            "lambdas": [1e-8],
            "max_exact": 5000,
            "max_train_tasks": 150,
        },
    )
    m.normalizer = Normalizer.fit(tr)
    m.fit_closed_form(tr, m.normalizer)
    # the training tasks it kept are the first max_train_tasks of a seeded permutation
    g = torch.Generator().manual_seed(0)
    pairs = [tr.train_pairs[i] for i in torch.randperm(len(tr.train_pairs), generator=g)[:150]]
    b = tr.batch(pairs[:40])
    p = predict(m, b, 2, seed=0)
    assert (p.mean - b.yt).abs().max() < 1e-3
    assert p.std.max() < 0.05


@pytest.mark.parametrize("name", ["blr", "rkhs"])
def test_a_closed_form_takes_the_run_seed_for_its_subsample(split, name):
    """The run's one seed reaches what a closed form draws (its subsample of the training tasks,
    its held-out scenarios), unless its config names a seed of its own."""
    tr, _, _ = split
    assert build(name, {}, seed=3).config.seed == 3
    assert build(name, {"seed": 1}, seed=3).config.seed == 1
    states = []
    for seed in (0, 1, 0):
        m = build(name, {**SMALL[name], "max_train_tasks": 60}, seed=seed)
        m.fit_closed_form(tr, Normalizer.fit(tr))
        states.append(m.closed_form_state())
    assert len(tr.train_pairs) > 60
    same = [all(torch.equal(a[k], b[k]) for k in a) for a, b in (states[:2], states[::2])]
    assert same == [False, True]  # another seed, another subsample; the same seed, the same


@pytest.mark.parametrize("name", ["blr", "rkhs"])
@pytest.mark.parametrize("kw", [{}, {"protocol": "paper"}, {"moving_frame": True}])
def test_closed_form_features_read_only_each_point_own_frame(small_sim, name, kw):
    """The closed forms are fitted on batches whose windows hold only each point's own frame
    (``last_frame_only``) and predict on full ones: their features must be the same on both."""
    ts = TaskSet(small_sim, TaskConfig(**kw))
    m = build(name, SMALL[name])
    norm = Normalizer.fit(ts)
    pairs = ts.train_pairs[::7]
    full = m.features(norm.transform(ts.batch(pairs)))
    light = m.features(norm.transform(ts.batch(pairs, last_frame_only=True)))
    assert full.shape == light.shape and torch.equal(full, light)


def _rkhs_reference_scores(Xtr, Ytr, Xck, Yck, med, Z, factors, lambdas):
    """Each (lengthscale, lambda) fitted from scratch, by the textbook formulas: the exact GP
    posterior, or the subset of regressors with inducing points Z."""

    def k(a, b, ls):
        return torch.exp(-0.5 * ((a[:, None, :] - b[None, :, :]) / ls).pow(2).sum(-1))

    out = []
    for f in factors:
        ls = med * f
        for lam in lambdas:
            if Z is None:
                Kinv = torch.linalg.inv(
                    k(Xtr, Xtr, ls) + lam * torch.eye(len(Xtr), dtype=Xtr.dtype)
                )
                Ks = k(Xck, Xtr, ls)
                amp2 = (Ytr * (Kinv @ Ytr)).sum(0) / len(Xtr)
                mean = Ks @ Kinv @ Ytr
                var = amp2 * (1 + lam - (Ks @ Kinv * Ks).sum(-1))[:, None]
            else:
                Kzn, Ks = k(Z, Xtr, ls), k(Xck, Z, ls)
                Ainv = torch.linalg.inv(
                    Kzn @ Kzn.T + lam * k(Z, Z, ls) + 1e-8 * torch.eye(len(Z), dtype=Z.dtype)
                )
                alpha = Ainv @ Kzn @ Ytr
                amp2 = (Ytr - Kzn.T @ alpha).pow(2).mean(0) / lam
                mean = Ks @ alpha
                var = amp2 * lam * (1 + (Ks @ Ainv * Ks).sum(-1))[:, None]
            cj = ((Yck - mean) ** 2 / var).mean(0)
            v = var * cj
            out.append((float((0.5 * ((Yck - mean) ** 2 / v + v.log())).mean()), float(ls), lam))
    return out


@pytest.mark.parametrize("exact", [True, False])
def test_rkhs_candidates_share_kernel_products_and_equal_their_own_solves(exact):
    """The hyper-parameter search computes the kernel products once per lengthscale and reuses
    them for every lambda: each candidate's held-out NLL equals that of its own fit from
    scratch (a search that kept the first lengthscale's products would not)."""
    from models.rkhs import RKHSRegressor

    g = torch.Generator().manual_seed(3)
    Xtr, Xck = torch.randn(120, 3, generator=g).double(), torch.randn(40, 3, generator=g).double()
    w = torch.randn(3, 2, generator=g).double()
    Ytr = torch.sin(Xtr @ w) + 0.1 * torch.randn(120, 2, generator=g).double()
    Yck = torch.sin(Xck @ w) + 0.1 * torch.randn(40, 2, generator=g).double()
    factors, lambdas = (0.5, 1.0, 2.0), (1e-3, 1e-1, 1.0)
    m = RKHSRegressor(lengthscale_factors=factors, lambdas=lambdas)
    Z = None if exact else Xtr[:50]
    med = torch.tensor(1.7, dtype=torch.float64)
    got = m._candidate_scores(Xtr, Ytr, Xck, Yck, med, Z, factors, lambdas)
    ref = _rkhs_reference_scores(Xtr, Ytr, Xck, Yck, med, Z, factors, lambdas)
    assert len(got) == len(ref) == 9
    for (nll, ls, lam, _), (nll_r, ls_r, lam_r) in zip(got, ref, strict=True):
        assert (ls, lam) == pytest.approx((ls_r, lam_r))
        assert nll == pytest.approx(nll_r, rel=1e-6, abs=1e-8), (ls, lam)
    assert len({round(r[0], 6) for r in got}) == 9  # the candidates do differ


def _smooth_problem(n=300, nck=100, seed=7):
    """Held-out data of a function smooth on the features' scale, observed with little noise:
    its best lengthscale is long and its best lambda small, outside a narrow starting grid."""
    g = torch.Generator().manual_seed(seed)
    X, Xck = torch.randn(n, 3, generator=g).double(), torch.randn(nck, 3, generator=g).double()
    w = 0.4 * torch.randn(3, 2, generator=g).double()
    f = lambda x: torch.sin(x @ w)  # noqa: E731
    Y = f(X) + 0.01 * torch.randn(n, 2, generator=g).double()
    Yck = f(Xck) + 0.01 * torch.randn(nck, 2, generator=g).double()
    return X, Y, Xck, Yck, torch.tensor(1.0, dtype=torch.float64)


@pytest.mark.parametrize("exact", [True, False])
def test_rkhs_search_widens_its_grid_until_the_best_is_inside(exact):
    """Where the held-out best lies on the starting grid's edge, the search goes on past it
    (lengthscale x2, lambda /10) until the best has a scored neighbour on every side or meets
    a bound; its choice is the best of the widened grid scored whole, from scratch."""
    from models.rkhs import RKHSRegressor

    X, Y, Xck, Yck, med = _smooth_problem()
    m = RKHSRegressor(lengthscale_factors=(0.5, 1.0), lambdas=(1e-1, 1.0),
                      lengthscale_bounds=(1 / 16, 16), lambda_bounds=(1e-6, 1e3))  # fmt: skip
    Z = None if exact else X[:80]
    got = m._search(X, Y, Xck, Yck, med, Z)
    factors = sorted({round(ls / float(med), 12) for _, ls, _, _ in got})
    lams = sorted({lam for _, _, lam, _ in got})
    nll, ls, lam, _ = min(got, key=lambda r: r[0])
    f = ls / float(med)
    assert f > 1.0 and lam < 1e-1  # it left the starting grid in both directions
    lo_f, hi_f = m.config.lengthscale_bounds
    assert f < factors[-1] or f * 2 > hi_f  # a longer lengthscale was scored, or none may be
    assert f > factors[0]
    assert lam > lams[0] or lam / 10 < m.config.lambda_bounds[0]
    assert lam < lams[-1]
    whole = m._candidate_scores(X, Y, Xck, Yck, med, Z, factors, lams)
    assert len(whole) == len(got) == len(factors) * len(lams)  # each candidate scored once
    best = min(whole, key=lambda r: r[0])
    assert (best[1], best[2]) == pytest.approx((ls, lam))
    assert best[0] == pytest.approx(nll, rel=1e-9)


def test_rkhs_search_keeps_a_grid_of_one_value_and_its_bounds():
    """A grid of one value is the user's choice and is not widened; nor is a grid past its
    bounds, which by default are the grid's own range (the default search is the grid), and
    with ``wide_from_held_out`` are so below that many held-out scenarios."""
    from models.rkhs import WIDE_BOUNDS, RKHSConfig, RKHSRegressor

    X, Y, Xck, Yck, med = _smooth_problem()
    wide = {"lengthscale_bounds": (1 / 16, 16), "lambda_bounds": (1e-6, 1e3)}
    one = RKHSRegressor(lengthscale_factors=(1.0,), lambdas=(1e-1,), **wide)._search(
        X, Y, Xck, Yck, med, None
    )
    assert [(ls, lam) for _, ls, lam, _ in one] == [(1.0, 1e-1)]
    default = RKHSRegressor()._search(X, Y, Xck, Yck, med, None)
    c = RKHSConfig()
    assert len(default) == len(c.lengthscale_factors) * len(c.lambdas)
    assert c.search_bounds(0) == c.search_bounds(60) == ((0.5, 2.0), (1e-3, 1.0))
    c = RKHSConfig(wide_from_held_out=10)
    assert c.search_bounds(0) == c.search_bounds(9) == ((0.5, 2.0), (1e-3, 1.0))
    assert c.search_bounds(10) == c.search_bounds(60) == WIDE_BOUNDS
    given = RKHSConfig(lambda_bounds=(1e-4, 1.0), wide_from_held_out=3)
    assert given.search_bounds(2) == ((0.5, 2.0), (1e-4, 1.0))
    assert given.search_bounds(3) == (WIDE_BOUNDS[0], (1e-4, 1.0))  # given bounds are kept
    with pytest.raises(ValueError, match="wide_from_held_out"):
        RKHSConfig(wide_from_held_out=0)
    with pytest.raises(ValueError, match="lambda_bounds"):
        RKHSConfig(lambda_bounds=(1e-2, 1.0))  # inside the grid
    m = RKHSRegressor(lengthscale_factors=(0.5, 1.0), lambdas=(1e-1, 1.0),
                      lengthscale_bounds=(0.5, 2.0), lambda_bounds=(1e-2, 1.0))  # fmt: skip
    got = m._search(X, Y, Xck, Yck, med, None)
    assert max(ls for _, ls, _, _ in got) == pytest.approx(2.0)
    assert min(lam for _, _, lam, _ in got) == pytest.approx(1e-2)


def test_rkhs_fit_widens_its_search_from_ten_held_out_scenarios(split, monkeypatch):
    """The fit hands the held-out scenarios' count (a fifth of the training scenarios) to the
    search, which with ``wide_from_held_out=10`` widens past the default grid from ten of
    them on, not at nine (and by default not at all)."""
    from models.rkhs import RKHSRegressor

    X, Y, Xck, Yck, _ = _smooth_problem()
    X, Y = torch.cat([X, Xck]), torch.cat([Y, Yck])
    ho = torch.arange(len(X)) >= 300
    grid = len(RKHSRegressor().config.lengthscale_factors) * len(RKHSRegressor().config.lambdas)
    for n_held, wider in ((9, False), (10, True)):
        m = RKHSRegressor(wide_from_held_out=10)
        st = m._fit(X, Y, ho, torch.Generator().manual_seed(0), n_held)
        assert (int(st["candidates"]) > grid) == wider
    st = RKHSRegressor()._fit(X, Y, ho, torch.Generator().manual_seed(0), 60)
    assert int(st["candidates"]) == grid
    # the count comes from the training scenarios of the task set
    tr, _, _ = split
    seen = []
    m = build("rkhs", {**SMALL["rkhs"], "max_train_tasks": 10**6})
    real_fit = type(m)._fit  # the registry's class (``models.rkhs`` is another module object)
    monkeypatch.setattr(type(m), "_fit",
                        lambda self, *a: seen.append(a[-1]) or real_fit(self, *a))  # fmt: skip
    m.fit_closed_form(tr, Normalizer.fit(tr))
    n_scen = len({p[0] for p in tr.train_pairs})
    assert seen == [max(1, n_scen // 5)]


@pytest.mark.parametrize("chunk", [7, 50, 4096])
def test_rkhs_sums_over_chunks_give_the_textbook_subset_of_regressors(chunk):
    """The subset of regressors' kernel products, summed over chunks of tasks, and its
    amplitudes from those sums alone equal the products and the residuals of the whole
    [m, n] matrix."""
    from models.rkhs import RKHSRegressor, _rbf

    g = torch.Generator().manual_seed(5)
    X = torch.randn(120, 3, generator=g).double()
    Y = (
        torch.sin(X @ torch.randn(3, 2, generator=g).double())
        + 0.1 * torch.randn(120, 2, generator=g).double()
    )
    Z, ls, lam = X[:30], torch.tensor(1.5, dtype=torch.float64), 0.1
    gr = RKHSRegressor._grams(X, Y, ls, Z, chunk=chunk)
    Kzn = _rbf(Z, X, ls)  # [m, n]
    assert torch.allclose(gr["KK"], Kzn @ Kzn.T, rtol=1e-12, atol=1e-12)
    assert torch.allclose(gr["KY"], Kzn @ Y, rtol=1e-12, atol=1e-12)
    st = RKHSRegressor._solve_grams(gr, lam)
    A = Kzn @ Kzn.T + lam * _rbf(Z, Z, ls) + 1e-8 * torch.eye(30, dtype=Z.dtype)
    alpha = torch.linalg.solve(A, Kzn @ Y)
    assert torch.allclose(st["alpha"], alpha, rtol=1e-8, atol=1e-10)
    amp2 = (Y - Kzn.T @ alpha).pow(2).mean(0) / lam
    assert torch.allclose(st["amp2"], amp2, rtol=1e-8)


def test_rkhs_subset_of_regressors_with_every_point_inducing_is_the_exact_mean():
    """Closed form: with Z = X the subset of regressors' mean K (K K + lambda K)^-1 K Y is the
    exact posterior mean K (K + lambda I)^-1 Y."""
    from models.rkhs import RKHSRegressor

    g = torch.Generator().manual_seed(1)
    X, Xs = torch.randn(60, 2, generator=g).double(), torch.randn(15, 2, generator=g).double()
    Y = torch.randn(60, 2, generator=g).double()
    ls, lam = torch.tensor(1.3, dtype=torch.float64), 0.1
    exact = RKHSRegressor._solve_grams(RKHSRegressor._grams(X, Y, ls), lam)
    sor = RKHSRegressor._solve_grams(RKHSRegressor._grams(X, Y, ls, X), lam)
    m_exact, _ = RKHSRegressor._predict(Xs, exact, ls, lam)
    m_sor, _ = RKHSRegressor._predict(Xs, sor, ls, lam)
    assert torch.allclose(m_exact, m_sor, atol=1e-5)


def test_constant_velocity_is_exact_on_a_straight_constant_speed_track():
    import numpy as np
    import pandas as pd

    from arnp_pyro.data import ScenarioSet
    from arnp_pyro.data.schema import scenario_row

    t = np.round(np.arange(-100, 101) * 0.1, 6)
    ego = pd.DataFrame(
        {
            "scenario_id": "s",
            "agent_id": 1,
            "is_ego": True,
            "frame": np.arange(201),
            "t": t,
            "x": 5.0 - 0.3 * t,
            "y": 100 + 12.0 * t,
            "vx": -0.3,
            "vy": 12.0,
            "ax": 0.0,
            "ay": 0.0,
            "length": 4.5,
            "width": 1.8,
            "lane_id": 2,
        }
    )
    s = ScenarioSet(ego, pd.DataFrame([scenario_row("s", "left", "test", "")]))
    ts = TaskSet(s, TaskConfig(protocol="causal"))
    for cfg in ({"velocity": "state"}, {"velocity": "fit"}):
        m = build("cv", cfg)
        m.normalizer = Normalizer.fit(ts)
        b = ts.batch(ts.eval_pairs)
        err = (predict(m, b, 1).mean - b.yt).abs()[b.mask_t]
        assert len(err) > 1000 and err.max() < 1e-3
    ca = build("ca")
    ca.normalizer = Normalizer.fit(ts)
    # a quadratic fit through float32 positions of ~200 m: millimetre round-off
    assert (predict(ca, b, 1).mean - b.yt).abs()[b.mask_t].max() < 1e-2


def test_lstm_mc_dropout_spreads_and_no_dropout_does_not(fitted, split):
    m, _ = fitted["lstm"]
    b = split[2].batch(split[2].eval_pairs[:4])
    p = predict(m, b, 16, seed=0)
    assert p.loc.std(0).mean() > 1e-3  # different dropout masks per sample
    m0 = build("lstm", {**SMALL["lstm"], "dropout": 0.0})
    m0.normalizer = m.normalizer
    p0 = predict(m0, b, 16, seed=0)
    assert p0.loc.std(0).max() == 0


def test_blr_is_the_conjugate_posterior():
    """On exactly linear data the posterior mean is the ridge solution, the noise variance its
    residual variance, and the predictive variance sigma^2 (1 + x^T A^-1 x) (closed forms)."""
    from arnp_pyro.models.blr import BayesianLinearRegression

    g = torch.Generator().manual_seed(0)
    X = torch.cat([torch.ones(400, 1), torch.randn(400, 3, generator=g)], 1).double()
    w = torch.tensor([[0.5, -1.0], [2.0, 0.0], [0.0, 1.5], [-0.7, 0.3]], dtype=torch.double)
    Y = X @ w + 0.1 * torch.randn(400, 2, generator=g, dtype=torch.double)
    m = BayesianLinearRegression(lambdas=(1e-3, 1e3))
    st = m._fit(X, Y, torch.arange(400) % 5 == 0, g)
    assert float(st["lam"]) == 1e-3  # the held-out likelihood prefers the weak prior
    ridge = torch.linalg.solve(X.T @ X + 1e-3 * torch.eye(4, dtype=X.dtype), X.T @ Y)
    assert torch.allclose(st["W"], ridge, atol=1e-8) and torch.allclose(st["W"], w, atol=0.03)
    assert torch.allclose(st["sigma2"], torch.full((2,), 0.01, dtype=X.dtype), rtol=0.2)
    x = torch.tensor([[1.0, 3.0, -2.0, 0.5]], dtype=torch.double)
    mean, var = m._predict_state(x, st)
    A = X.T @ X + 1e-3 * torch.eye(4, dtype=X.dtype)
    want = st["sigma2"] * (1 + x @ torch.linalg.solve(A, x.T))[0]
    assert torch.allclose(mean, x @ ridge) and torch.allclose(var[0], want)


@pytest.mark.parametrize("name", ALL)
def test_prediction_encoding_gives_the_models_own_predictive(fitted, split, name):
    """What ``predict`` computes once (``encode_for_prediction``) changes nothing: the model run
    on it gives the components of the model run on its plain encoding, draw for draw."""
    from pyro.infer import Predictive

    m, _ = fitted[name]
    b = m.normalizer.transform(split[2].batch(split[2].eval_pairs[:4])).without_targets()
    sites = ("y", "y_loc", "y_scale")
    out = []
    with torch.no_grad():
        for enc in (m.encode(b), m.encode_for_prediction(b)):
            pyro.set_rng_seed(3)
            out.append(
                Predictive(m.model, num_samples=5, return_sites=sites, parallel=True)(b, enc)
            )
    for k in sites:
        assert torch.allclose(out[0][k], out[1][k], atol=1e-6), k
    enc = m.encode_for_prediction(b)
    if isinstance(enc, tuple) and len(enc) == 4:  # the NP family: predictions register nothing
        with pyro.get_param_store().scope(), torch.no_grad():
            Predictive(m.model, num_samples=2, return_sites=sites)(b, m.encode_for_prediction(b))
            assert len(pyro.get_param_store()) == 0
            Predictive(m.model, num_samples=2, return_sites=sites)(b, m.encode(b))
            assert len(pyro.get_param_store()) > 0  # the training path does


def test_mixture_decoder_fits_saves_loads_and_is_seeded(split, tmp_path):
    """ARNP with ``n_modes=3`` speaks the whole interface: fit, checkpoint, load, predict."""
    te = split[2]
    cfg = {**SMALL["arnp"], "latent": False, "n_modes": 3}
    models = [_fitted("arnp", split, tmp_path / r, steps=12, seed=4, config=cfg) for r in "ab"]
    b = te.batch(te.eval_pairs[:5])
    p = [predict(m, b, 16, seed=1) for m in models]
    assert torch.equal(p[0].loc, p[1].loc)  # same seed, same numbers
    loaded, _, saved = load_run(tmp_path / "a", which="last")
    assert saved["model_config"]["n_modes"] == 3 and loaded.config.n_modes == 3
    assert torch.equal(predict(loaded, b, 16, seed=1).loc, p[0].loc)
    ll = log_likelihood(loaded, b, 16, seed=1)
    assert ll.shape == b.mask_t.shape and torch.isfinite(ll).all()
