"""ARNP as a Pyro model/guide pair: eq. 5, shapes, padding, gradients, bad input."""

import math

import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro.infer import SVI, Trace_ELBO, TraceMeanField_ELBO
from pyro.optim import ClippedAdam
from torch.distributions import Normal, kl_divergence

from arnp_pyro.data import Normalizer, TaskConfig, TaskSet
from arnp_pyro.data.tasks import Batch
from arnp_pyro.inference import PerPointELBO, predict
from arnp_pyro.models import build
from arnp_pyro.models.base import ForecastModel

SMALL = {
    "rnn_hidden": 16,
    "hidden": [32, 32],
    "decoder_hidden": [32],
    "latent_dim": 8,
    "n_heads": 2,
}


@pytest.fixture(scope="module")
def tasks(small_sim):
    return TaskSet(small_sim, TaskConfig())


@pytest.fixture
def nbatch(tasks):
    n = Normalizer.fit(tasks)
    return n.transform(tasks.batch(tasks.eval_pairs[::23][:4]))


def _eq5(m, b, n_samples):
    """ELBO of eq. 5 written by hand with torch.distributions and kl_divergence."""
    hc, ht = m.encode(b)
    loc_c, sc_c = m.latent_encoder(hc, b.yc, b.mask_c)  # q(z | s_C)
    loc_t, sc_t = m.latent_encoder(
        torch.cat([hc, ht], 1), torch.cat([b.yc, b.yt], 1), torch.cat([b.mask_c, b.mask_t], 1)
    )  # q(z | s_T)
    z = Normal(loc_t, sc_t).sample((n_samples,))  # [S, B, 1, dz]
    loc_y, sc_y = m.decode(b, hc, ht, z)  # [S, B, Nt, d]
    ll = (Normal(loc_y, sc_y).log_prob(b.yt).sum(-1) * b.mask_t).sum(-1).mean(0)  # [B]
    kl = kl_divergence(Normal(loc_t, sc_t), Normal(loc_c, sc_c)).sum(-1)[:, 0]  # [B]
    return float((ll - kl).sum()), float(kl.sum())


@torch.no_grad()
def test_trace_elbo_is_equation_5(nbatch):
    m = build("arnp", SMALL)
    torch.manual_seed(0)
    for p in m.latent_encoder.parameters():  # make the KL term large enough to matter
        p.add_(0.3 * torch.randn_like(p))
    ref, kl = _eq5(m, nbatch, 20000)
    assert kl > 1.0
    n = 20000
    trace = -Trace_ELBO(num_particles=n, vectorize_particles=True, max_plate_nesting=2).loss(
        m.model, m.guide, nbatch
    )
    mf = -TraceMeanField_ELBO(num_particles=n, vectorize_particles=True, max_plate_nesting=2).loss(
        m.model, m.guide, nbatch
    )
    assert trace == pytest.approx(ref, rel=2e-3, abs=0.5)
    assert mf == pytest.approx(ref, rel=2e-3, abs=0.5)


class _Conjugate(ForecastModel):
    """y_i ~ N(z, sigma), z ~ N(0, 1): the posterior is Normal in closed form."""

    name = "conjugate"

    def __init__(self, sigma):
        super().__init__(None)
        self.sigma = sigma
        self.loc = torch.nn.Parameter(torch.zeros(1))
        self.raw = torch.nn.Parameter(torch.zeros(1))

    def model(self, batch, enc=None):
        pyro.module(self.name, self)
        with pyro.plate("tasks", batch.yc.shape[0], dim=-2):
            z = pyro.sample("z", dist.Normal(torch.zeros(1, 1, 1), 1.0).to_event(1))
            self.emit(
                batch,
                z.expand(*z.shape[:-2], batch.mask_t.shape[-1], 1),
                torch.full_like(z, self.sigma).expand(*z.shape[:-2], batch.mask_t.shape[-1], 1),
            )

    def guide(self, batch, enc=None):
        pyro.module(self.name, self)
        with pyro.plate("tasks", batch.yc.shape[0], dim=-2):
            pyro.sample(
                "z",
                dist.Normal(
                    self.loc.view(1, 1, 1), torch.nn.functional.softplus(self.raw).view(1, 1, 1)
                ).to_event(1),
            )


def _observations(y):
    """A one-task batch whose targets are the observations ``y`` [1, n, 1] of the model."""
    n = y.shape[1]
    return Batch(
        xc=torch.zeros(1, 1, 1, 1),
        yc=torch.zeros(1, 1, 1),
        xt=torch.zeros(1, n, 1, 1),
        yt=y,
        mask_c=torch.ones(1, 1, dtype=torch.bool),
        mask_t=torch.ones(1, n, dtype=torch.bool),
        t0=torch.zeros(1),
        lead=torch.zeros(1, n),
    )


def test_svi_recovers_conjugate_posterior():
    torch.manual_seed(1)
    n, sigma = 12, 0.7
    y = 1.3 + sigma * torch.randn(1, n, 1)
    b = _observations(y)
    m = _Conjugate(sigma)
    svi = SVI(
        m.model,
        m.guide,
        ClippedAdam({"lr": 0.02, "lrd": 0.999}),
        PerPointELBO(Trace_ELBO(num_particles=16, vectorize_particles=True, max_plate_nesting=2)),
    )
    for _ in range(2500):
        svi.step(b)
    prec = 1 + n / sigma**2
    post_mean = float(y.sum() / sigma**2 / prec)
    post_sd = prec**-0.5
    assert float(m.loc.detach()) == pytest.approx(post_mean, abs=0.03)
    assert float(torch.nn.functional.softplus(m.raw.detach())) == pytest.approx(post_sd, rel=0.1)


def test_trace_shapes(nbatch):
    m = build("arnp", SMALL)
    tr = pyro.poutine.trace(m.guide).get_trace(nbatch)
    tm = pyro.poutine.trace(pyro.poutine.replay(m.model, trace=tr)).get_trace(nbatch)
    tm.compute_log_prob()
    B, Nt = nbatch.mask_t.shape
    assert tm.nodes["z"]["value"].shape == (B, 1, 8)
    assert tm.nodes["y"]["fn"].batch_shape == (B, Nt)
    assert tm.nodes["y"]["fn"].event_shape == (2,)
    assert tm.nodes["z"]["fn"].event_shape == (8,)
    shapes = tm.format_shapes()
    assert "tasks" in shapes and "targets" in shapes


def _pad(b: Batch, extra_c=5, extra_t=7) -> Batch:
    def cat(x, k, fill):
        pad = torch.full((x.shape[0], k, *x.shape[2:]), fill, dtype=x.dtype)
        return torch.cat([x, pad], 1)

    return Batch(
        xc=cat(b.xc, extra_c, 3.0),
        yc=cat(b.yc, extra_c, -9.0),
        xt=cat(b.xt, extra_t, 2.0),
        yt=cat(b.yt, extra_t, 7.0),
        mask_c=cat(b.mask_c, extra_c, False),
        mask_t=cat(b.mask_t, extra_t, False),
        t0=b.t0,
        lead=cat(b.lead, extra_t, 9.0),
        scenario=b.scenario,
    )


@pytest.mark.parametrize("name", ["arnp", "anp", "np", "rmin"])
def test_padding_has_no_effect(nbatch, name):
    m = build(name, SMALL if name != "np" else {"hidden": [16, 32], "latent_dim": 8})
    padded = _pad(nbatch)
    Nt = nbatch.mask_t.shape[1]
    elbo = Trace_ELBO(max_plate_nesting=2)
    pyro.set_rng_seed(3)
    a = elbo.loss(m.model, m.guide, nbatch)
    pyro.set_rng_seed(3)
    b = elbo.loss(m.model, m.guide, padded)
    assert a == pytest.approx(b, rel=1e-5)
    m.normalizer = Normalizer()
    pa = predict(m, nbatch, 4, seed=5)
    pb = predict(m, padded, 4, seed=5)
    assert torch.allclose(pa.loc, pb.loc[:, :, :Nt], atol=1e-5)


def test_gradients_reach_every_parameter(nbatch):
    m = build("arnp", SMALL)
    loss = PerPointELBO(Trace_ELBO(max_plate_nesting=2))(m.model, m.guide, nbatch, m.encode(nbatch))
    loss.backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, missing


def test_empty_context_uses_the_prior(nbatch):
    m = build("arnp", SMALL)
    m.normalizer = Normalizer()
    empty = Batch(**{**nbatch.__dict__, "mask_c": torch.zeros_like(nbatch.mask_c)})
    p = predict(m, empty, 8, seed=0)
    assert torch.isfinite(p.samples).all()
    hc, _ = m.encode(empty)
    loc, scale = m.latent_encoder(hc, empty.yc, empty.mask_c)
    loc0, scale0 = m.latent_encoder(hc[:, :0], empty.yc[:, :0], empty.mask_c[:, :0])
    assert torch.allclose(loc, loc0) and torch.allclose(scale, scale0)
    loss = Trace_ELBO(max_plate_nesting=2).loss(m.model, m.guide, empty)
    assert torch.isfinite(torch.tensor(loss))


@torch.no_grad()
def test_latent_at_mean_is_the_decoder_at_the_prior_mean(nbatch):
    m = build("arnp", SMALL)
    m.normalizer = Normalizer()
    p = predict(m, nbatch, 6, seed=1, latent_at_mean=True)
    assert torch.allclose(p.loc, p.loc[:1].expand_as(p.loc))  # one component, S times
    hc, ht = m.encode(nbatch)
    z, _ = m.latent_encoder(hc, nbatch.yc, nbatch.mask_c)  # mean of q(z | s_C) [B, 1, dz]
    loc, scale = m.decode(nbatch, hc, ht, z)
    assert torch.allclose(p.loc[0], loc, atol=1e-5) and torch.allclose(p.scale[0], scale, atol=1e-5)
    sampled = predict(m, nbatch, 6, seed=1)
    assert not torch.allclose(sampled.loc[0], sampled.loc[1])  # z sampled: components differ
    assert torch.isfinite(p.samples).all() and not torch.allclose(p.samples[0], p.samples[1])


def test_beta_nll_weights_the_likelihood_by_the_detached_spread(nbatch):
    from pyro import poutine

    from arnp_pyro.models.base import BetaNLLNormal

    loc = torch.tensor([0.3, -1.0], requires_grad=True)
    scale = torch.tensor([0.5, 2.0], requires_grad=True)
    y = torch.tensor([1.0, 0.0])
    BetaNLLNormal(loc, scale).log_prob(y).sum().backward()
    ref_loc, ref_scale = loc.detach().requires_grad_(), scale.detach().requires_grad_()
    lp = Normal(ref_loc, ref_scale).log_prob(y)
    g_full = torch.autograd.grad((lp * ref_scale).sum(), ref_scale, retain_graph=True)[0]
    (lp * ref_scale.detach()).sum().backward()  # the weight sigma^(2*0.5) takes no gradient
    assert torch.allclose(loc.grad, ref_loc.grad) and torch.allclose(scale.grad, ref_scale.grad)
    assert not torch.allclose(scale.grad, g_full)

    m = build("arnp", {**SMALL, "likelihood": "beta-nll"})
    tr = poutine.trace(m.model).get_trace(nbatch)
    tr.compute_log_prob()
    lo, sc = tr.nodes["y_loc"]["value"], tr.nodes["y_scale"]["value"]  # [B, Nt, d]
    want = (Normal(lo, sc).log_prob(nbatch.yt) * sc).sum(-1) * nbatch.mask_t  # [B, Nt]
    assert torch.allclose(tr.nodes["y"]["log_prob"], want, atol=1e-5)
    with pytest.raises(ValueError, match="likelihood must be"):
        build("arnp", {**SMALL, "likelihood": "beta"})


def test_bad_input_is_named(nbatch):
    m = build("arnp", SMALL)
    wrong = Batch(**{**nbatch.__dict__, "xc": nbatch.xc[..., :-1], "xt": nbatch.xt[..., :-1]})
    with pytest.raises(ValueError, match="features per frame"):
        m.encode(wrong)
    nan = nbatch.xt.clone()
    nan[0, 3, 2, 1] = float("nan")
    with pytest.raises(
        ValueError, match=r"batch.xt holds a non-finite value at index \[0, 3, 2, 1\]"
    ):
        m.encode(Batch(**{**nbatch.__dict__, "xt": nan}))
    with pytest.raises(ValueError, match="does not match"):
        Batch(**{**nbatch.__dict__, "yt": nbatch.yt[:, :3]})
    with pytest.raises(ValueError, match="needs the targets"):
        m.guide(nbatch.without_targets())


def test_iwae_bound_tends_to_the_exact_marginal_likelihood():
    """Conjugate Normal model y_i = z + N(0, sigma^2), z ~ N(0, 1), guide left at the prior:
    the importance-weighted bound grows with K and reaches log p(y) in closed form."""
    from arnp_pyro.inference.svi import TraceIWAE

    torch.manual_seed(2)
    n, sigma = 6, 0.7
    y = 1.1 + sigma * torch.randn(1, n, 1)
    b = _observations(y)
    m = _Conjugate(sigma)
    with torch.no_grad():
        m.raw.fill_(math.log(math.e - 1))  # softplus = 1: q(z) is the prior
    cov = sigma**2 * torch.eye(n) + torch.ones(n, n)
    exact = float(dist.MultivariateNormal(torch.zeros(n), cov).log_prob(y[0, :, 0]))

    def bound(k, reps=20):
        loss = TraceIWAE(num_particles=k, vectorize_particles=True, max_plate_nesting=2)
        with torch.no_grad():
            return (
                sum(-float(loss.differentiable_loss(m.model, m.guide, b)) for _ in range(reps))
                / reps
            )

    b1 = -float(
        Trace_ELBO(
            num_particles=2000, vectorize_particles=True, max_plate_nesting=2
        ).differentiable_loss(m.model, m.guide, b)
    )
    b4, b5000 = bound(4), bound(5000, reps=4)
    assert b1 < b4 < b5000 <= exact + 0.02
    assert b5000 == pytest.approx(exact, abs=0.05)
    with pytest.raises(ValueError, match="num_particles >= 2"):
        TraceIWAE(num_particles=1, max_plate_nesting=2).differentiable_loss(m.model, m.guide, b)


class _ConjugateWithPrior(_Conjugate):
    """:class:`_Conjugate` whose ``prior_guide`` is its prior N(0, 1), as a forecast draws z."""

    def prior_guide(self, batch, enc=None):
        with pyro.plate("tasks", batch.yc.shape[0], dim=-2):
            pyro.sample("z", dist.Normal(torch.zeros(1, 1, 1), 1.0).to_event(1))


def test_predictive_objective_is_the_marginal_likelihood_with_z_from_the_prior():
    """The "ml" objective: with the prior as the guide, log 1/K sum_k p(y | z_k) is below
    log p(y) for K = 1 (Jensen) and reaches it in closed form as K grows, whatever the
    (posterior) guide's parameters; eq. 5's ELBO with a guide at the posterior's wrong place
    does not."""
    from arnp_pyro.inference.svi import FitConfig, TracePredictive, guide_for

    torch.manual_seed(3)
    n, sigma = 5, 0.6
    y = -0.8 + sigma * torch.randn(1, n, 1)
    b = _observations(y)
    m = _ConjugateWithPrior(sigma)
    with torch.no_grad():
        m.loc.fill_(3.0)  # a posterior guide far from the posterior: ml must not read it
    guide = guide_for(m, FitConfig(objective="ml"))
    assert guide == m.prior_guide and guide_for(m, FitConfig(objective="trace")) == m.guide
    cov = sigma**2 * torch.eye(n) + torch.ones(n, n)
    exact = float(dist.MultivariateNormal(torch.zeros(n), cov).log_prob(y[0, :, 0]))

    def objective(k, reps):
        loss = TracePredictive(num_particles=k, vectorize_particles=k > 1, max_plate_nesting=2)
        with torch.no_grad():
            return sum(-float(loss.differentiable_loss(m.model, guide, b)) for _ in range(reps))

    k1 = objective(1, 4000) / 4000
    big = objective(20000, 4) / 4
    assert k1 < exact - 0.3
    assert big == pytest.approx(exact, abs=0.03)
    elbo = -float(
        Trace_ELBO(
            num_particles=2000, vectorize_particles=True, max_plate_nesting=2
        ).differentiable_loss(m.model, m.guide, b)
    )
    assert elbo < exact - 1.0  # the mutant: the same estimator over eq. 5's guide


def test_prior_guide_reads_the_context_only(nbatch):
    """Counterfactual: other targets leave the prior guide's q(z | s_C) where it was, and move
    the posterior guide's q(z | s_T) (so the check can fail)."""
    m = build("arnp", SMALL)
    other = Batch(**{**nbatch.__dict__, "yt": nbatch.yt + 1.5})

    def z_site(guide, batch):
        with torch.no_grad():
            site = pyro.poutine.trace(guide).get_trace(batch).nodes["z"]["fn"].base_dist
        return site.loc, site.scale

    for a, b in zip(z_site(m.prior_guide, nbatch), z_site(m.prior_guide, other)):
        assert torch.equal(a, b)
    assert not torch.allclose(z_site(m.guide, nbatch)[0], z_site(m.guide, other)[0])
    want = m.latent_encoder(m.encode(nbatch)[0], nbatch.yc, nbatch.mask_c)
    with torch.no_grad():
        assert torch.allclose(z_site(m.prior_guide, nbatch)[0], want[0])


MODES = {**SMALL, "latent": False, "n_modes": 3}
SCOPES = ["point", "trajectory"]


@pytest.mark.parametrize("scope", SCOPES)
@torch.no_grad()
def test_modes_likelihood_is_the_mixture_marginal(nbatch, scope):
    """Per point: sum_t log sum_k pi_tk N(y_t | mu_tk, sigma_tk); per trajectory:
    log sum_k pi_k prod_{t valid} N(y_t | mu_tk, sigma_tk); both by hand."""
    from pyro import poutine

    m = build("arnp", {**MODES, "mode_weights": scope}, seed=0)
    hc, ht = m.encode(nbatch)
    logits, loc, scale = m._decode_modes(nbatch, hc, ht, None)  # [B, (Nt,) K], [B, Nt, K, d]
    B, Nt = nbatch.mask_t.shape
    assert logits.shape == ((B, Nt, 3) if scope == "point" else (B, 3))
    assert loc.shape == scale.shape == (B, Nt, 3, 2)
    lp = Normal(loc, scale).log_prob(nbatch.yt[:, :, None]).sum(-1)  # [B, Nt, K]
    mt = nbatch.mask_t[..., None]  # [B, Nt, 1]
    if scope == "point":
        per = torch.logsumexp(lp + torch.log_softmax(logits, -1), -1)  # [B, Nt]
        ref = float((per * nbatch.mask_t).sum())
    else:
        ref = float(torch.logsumexp((lp * mt).sum(1) + torch.log_softmax(logits, -1), -1).sum())
    for b in (nbatch, _pad(nbatch)):  # padding moves neither the weights nor the likelihood
        tr = poutine.trace(m.model).get_trace(b)
        assert not {"mode", "mode_u"} & set(tr.nodes)  # summed out when the targets are given
        assert float(tr.log_prob_sum()) == pytest.approx(ref, rel=1e-5)


@pytest.mark.parametrize("scope", SCOPES)
@torch.no_grad()
def test_modes_predictive_draws_each_mode_at_its_weight(nbatch, scope):
    m = build("arnp", {**MODES, "mode_weights": scope}, seed=0)
    m.normalizer = Normalizer()
    m.decoder.net[-1].bias[:3] = torch.tensor([1.5, 0.0, -1.0])  # weights far from uniform
    hc, ht = m.encode(nbatch)
    logits, loc, scale = m._decode_modes(nbatch, hc, ht, None)
    pi = torch.softmax(logits, -1)  # [B, (Nt,) K]
    pi = pi if scope == "point" else pi[:, None].expand(-1, loc.shape[1], -1)  # [B, Nt, K]
    S = 3000
    p = predict(m, nbatch, S, seed=2)
    # which mode each sample drew at each point, read off its component means
    d = (p.loc[..., None, :] - loc[None]).abs().sum(-1)  # [S, B, Nt, K]
    assert float(d.min(-1).values.max()) < 1e-5  # every component is one of the K modes
    k = d.argmin(-1)  # [S, B, Nt]
    freq = torch.nn.functional.one_hot(k, 3).float().mean(0)  # [B, Nt, K]
    valid = nbatch.mask_t
    assert torch.allclose(freq[valid], pi[valid], atol=0.035)
    idx = k[..., None, None].expand(-1, -1, -1, 1, 2)  # [S, B, Nt, 1, d]
    assert torch.allclose(p.scale, scale.expand(S, *scale.shape).gather(-2, idx)[..., 0, :])
    pm = predict(m, nbatch, 8, seed=2, latent_at_mean=True)  # no z; the mode is still drawn
    assert torch.isfinite(pm.samples).all()


@torch.no_grad()
def test_point_modes_keep_a_sample_in_one_mode_where_the_weights_do_not_change(nbatch):
    m = build("arnp", MODES, seed=0)
    m.normalizer = Normalizer()
    m.decoder.net[-1].weight[:3] = 0.0  # the logits are the bias alone: the same at every point
    m.decoder.net[-1].bias[:3] = torch.tensor([0.5, 0.0, -0.5])
    hc, ht = m.encode(nbatch)
    _, loc, _ = m._decode_modes(nbatch, hc, ht, None)
    p = predict(m, nbatch, 200, seed=0)
    k = (p.loc[..., None, :] - loc[None]).abs().sum(-1).argmin(-1)  # [S, B, Nt]
    first = k[:, :, :1].expand_as(k)
    assert torch.equal(k[:, nbatch.mask_t], first[:, nbatch.mask_t])  # one mode per sample
    assert len(torch.unique(k[:, 0, 0])) == 3  # and the samples visit every mode


def test_modes_refuse_a_likelihood_that_is_not_gaussian():
    with pytest.raises(ValueError, match="n_modes"):
        build("arnp", {**MODES, "likelihood": "mse"})
    with pytest.raises(ValueError, match="n_modes"):
        build("arnp", {**MODES, "n_modes": 0})
    with pytest.raises(ValueError, match="mode_weights"):
        build("arnp", {**MODES, "mode_weights": "task"})


def test_modes_learn_a_bimodal_outcome():
    """Identical inputs, targets at +1 or -1 (noise 0.05): two modes reach far below the best
    single Gaussian's NLL (variance 1: 0.5 log(2 pi e) = 1.42 a coordinate), towards the
    bimodal density's (-1.23 a coordinate with a mode per point, -1.46 per trajectory of three
    points, before the KL of z). Where they get in 300 steps moves with the rounding alone: over
    data seeds 0-4 at one and two torch threads, 300 and 600 steps, two modes ended at -0.40 to
    -1.25 and the trajectory's weights at -0.67 to -1.46, one mode at 1.40 to 1.42
    (2026-12-24, an AVX-512 machine: seed 0 at one thread gave -0.92, where -1.09 had been
    measured on another)."""
    torch.manual_seed(0)
    B, Nc, Nt, L = 64, 4, 3, 2
    sign = torch.randint(0, 2, (B, 1, 1)).float() * 2 - 1
    b = Batch(
        xc=torch.zeros(B, Nc, L, 8),
        yc=torch.zeros(B, Nc, 2),
        xt=torch.ones(B, Nt, L, 8),
        yt=sign.expand(B, Nt, 1).repeat(1, 1, 2) + 0.05 * torch.randn(B, Nt, 2),
        mask_c=torch.ones(B, Nc, dtype=torch.bool),
        mask_t=torch.ones(B, Nt, dtype=torch.bool),
        t0=torch.zeros(B),
        lead=torch.arange(1, Nt + 1).float().expand(B, Nt) * 0.1,
    )
    cfg = {**MODES, "n_features": 8, "n_modes": 2, "mean_function": "zero"}
    res = {}
    for k in (1, 2, "trajectory"):
        pyro.clear_param_store()
        pyro.set_rng_seed(0)
        m = build(
            "arnp",
            {**cfg, "n_modes": 2, "mode_weights": k}
            if k == "trajectory"
            else {**cfg, "n_modes": k},
            seed=0,
        )
        svi = SVI(m.model, m.guide, ClippedAdam({"lr": 1e-2}), Trace_ELBO(max_plate_nesting=2))
        for _ in range(300):
            svi.step(b)
        res[k] = Trace_ELBO(max_plate_nesting=2).loss(m.model, m.guide, b) / (B * Nt * 2)
    assert res[1] > 1.3  # a single Gaussian cannot do better than 1.42 (less the noise)
    assert res[2] < 0.0  # two modes of spread ~0.05: more than 1.3 below one mode
    assert res["trajectory"] < 0.0


def test_the_default_objective_and_its_particles():
    """ "ml" with 8 particles by default; a model without a latent path takes one (its 8 would
    be the same), and the paper's eq. 5 stays one argument away."""
    from arnp_pyro.inference.svi import FitConfig, TracePredictive, make_elbo

    cfg = FitConfig()
    assert (cfg.objective, cfg.num_particles) == ("ml", 8)
    assert make_elbo(cfg).num_particles == 8 and isinstance(make_elbo(cfg), TracePredictive)
    assert make_elbo(cfg, latent=False).num_particles == 1
    assert make_elbo(FitConfig(elbo="iwae"), latent=False).num_particles == 1
    eq5 = make_elbo(FitConfig(elbo="trace", num_particles=1))
    assert type(eq5) is Trace_ELBO and eq5.num_particles == 1
    assert (
        build("arnp", SMALL).has_latent and not build("arnp", {**SMALL, "latent": False}).has_latent
    )
