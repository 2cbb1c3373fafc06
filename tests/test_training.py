"""fit / checkpoints / resume / predict, and learning measured against constant velocity."""

import math

import pytest
import torch

from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import (
    CheckpointError,
    FitConfig,
    TrainingDiverged,
    fit,
    load_run,
    log_likelihood,
    predict,
)
from arnp_pyro.inference.checkpoint import load_checkpoint, restore_model
from arnp_pyro.models import build

SMALL = {
    "rnn_hidden": 16,
    "hidden": [32, 32],
    "decoder_hidden": [32],
    "latent_dim": 8,
    "n_heads": 2,
}


@pytest.fixture(scope="module")
def split_tasks(small_sim):
    s = small_sim.with_split(seed=0)
    return TaskSet(s.split("train")), TaskSet(s.split("val"))


def _params(m):
    return torch.cat([p.detach().flatten() for p in m.parameters()])


def _fit(tasks, run_dir=None, steps=12, seed=0, resume=False, model=None, **kw):
    tr, va = tasks
    m = model or build("arnp", SMALL, seed=seed)
    cfg = FitConfig(
        steps=steps,
        batch_size=4,
        val_every=6,
        log_every=3,
        checkpoint_every=6,
        val_tasks=8,
        val_samples=4,
        seed=seed,
        kl_anneal_steps=5,
        **kw,
    )
    r = fit(m, tr, va, cfg, run_dir=run_dir, resume=resume, progress=False)
    return m, r


def test_same_seed_same_numbers(split_tasks):
    a, ra = _fit(split_tasks, seed=1)
    b, rb = _fit(split_tasks, seed=1)
    c, _ = _fit(split_tasks, seed=2)
    assert torch.equal(_params(a), _params(b))
    assert ra.history == [{**h, "seconds": h2["seconds"]} for h, h2 in zip(rb.history, ra.history)]
    assert not torch.equal(_params(a), _params(c))


def test_fit_uses_its_threads_and_gives_the_caller_back_its_own(split_tasks, monkeypatch):
    from pyro.optim.clipped_adam import ClippedAdam

    seen = []
    step = ClippedAdam.step

    def spy(self, *a, **k):  # the thread count while a training step runs
        seen.append(torch.get_num_threads())
        return step(self, *a, **k)

    monkeypatch.setattr(ClippedAdam, "step", spy)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _fit(split_tasks, steps=3, num_threads=1)
        assert seen == [1, 1, 1]
        assert torch.get_num_threads() == 2  # was left at 1: every later test ran on one thread
    finally:
        torch.set_num_threads(before)


def test_interrupted_and_resumed_equals_uninterrupted(split_tasks, tmp_path):
    full, rfull = _fit(split_tasks, tmp_path / "full", steps=12)
    _fit(split_tasks, tmp_path / "cut", steps=6)  # "interrupted" after its step-6 checkpoint
    resumed, rres = _fit(split_tasks, tmp_path / "cut", steps=12, resume=True)
    assert torch.equal(_params(full), _params(resumed))
    assert rres.step == 12
    assert [h["loss"] for h in rfull.history] == [h["loss"] for h in rres.history]


def test_checkpoint_round_trip_identical_predictions(split_tasks, tmp_path):
    m, _ = _fit(split_tasks, tmp_path / "run")
    loaded, tcfg, cfg = load_run(tmp_path / "run", which="last")
    assert cfg["model"] == "arnp" and cfg["model_config"]["rnn_hidden"] == 16
    tr, va = split_tasks
    b = va.batch(va.eval_pairs[:5])
    p1 = predict(m, b, 8, seed=3)
    p2 = predict(loaded, b, 8, seed=3)
    assert torch.equal(p1.samples, p2.samples) and torch.equal(p1.loc, p2.loc)
    assert (tmp_path / "run" / "config.json").exists() and (tmp_path / "run" / "best.pt").exists()
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 4


def test_a_run_matches_its_settings_and_fields_added_later_at_their_default(split_tasks, tmp_path):
    import json
    from dataclasses import replace

    from arnp_pyro.inference.checkpoint import matches_run

    m, _ = _fit(split_tasks, tmp_path / "run")
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    fc, tc = FitConfig(**cfg["fit_config"]), split_tasks[0].config
    assert matches_run(tmp_path / "run", fc, tc, m)
    assert not matches_run(tmp_path / "run", replace(fc, lr=fc.lr * 2), tc, m)
    assert not matches_run(tmp_path / "run", fc, replace(tc, window=5), m)
    # a run written before TaskConfig had ``moving_frame``: the same settings at its default
    del cfg["task_config"]["moving_frame"]
    (tmp_path / "run" / "config.json").write_text(json.dumps(cfg))
    assert matches_run(tmp_path / "run", fc, tc, m)
    assert not matches_run(tmp_path / "run", fc, replace(tc, moving_frame=True), m)
    # a run written when ``objective`` was called ``elbo``: the same objective under its old name
    cfg["fit_config"]["elbo"] = cfg["fit_config"].pop("objective")
    (tmp_path / "run" / "config.json").write_text(json.dumps(cfg))
    assert matches_run(tmp_path / "run", fc, tc, m)
    other = "trace" if fc.objective != "trace" else "ml"
    assert not matches_run(tmp_path / "run", replace(fc, objective=other), tc, m)


def test_the_objective_keeps_its_old_name_with_a_deprecation():
    """``FitConfig(elbo=...)`` and ``cfg.elbo`` still work, each with a DeprecationWarning; the
    saved config holds ``objective`` alone; an unknown objective is refused by name."""
    from dataclasses import asdict, replace

    assert FitConfig().objective == "ml"  # the predictive objective is the default
    with pytest.warns(DeprecationWarning, match="objective"):
        old = FitConfig(elbo="trace")
    assert old.objective == "trace" and "elbo" not in asdict(old)
    with pytest.warns(DeprecationWarning, match="objective"):
        assert old.elbo == "trace"
    assert replace(old, steps=5).objective == "trace"  # replace keeps it, without a warning
    with pytest.raises(ValueError, match="FitConfig.objective must be one of"):
        FitConfig(objective="elbo5")


def test_arnp_train_takes_objective_and_its_old_name():
    from arnp_pyro.cli import build_parser

    base = ["train", "--model", "arnp", "--out", "x"]
    assert build_parser().parse_args(base).objective == "ml"
    assert build_parser().parse_args([*base, "--objective", "trace"]).objective == "trace"
    assert build_parser().parse_args([*base, "--elbo", "meanfield"]).objective == "meanfield"


def test_checkpoint_from_another_model_refused(split_tasks, tmp_path):
    _fit(split_tasks, tmp_path / "run")
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    with pytest.raises(CheckpointError, match="'arnp' given to 'anp'"):
        restore_model(build("anp", SMALL), state)
    with pytest.raises(CheckpointError, match="expected 'rmin'"):
        load_checkpoint(tmp_path / "run" / "checkpoint.pt", expect_model="rmin")
    with pytest.raises(CheckpointError, match="config differs.*rnn_hidden"):
        restore_model(build("arnp", {**SMALL, "rnn_hidden": 8}), state)
    # a checkpoint written before the config had ``n_modes``: the same model at its default
    old = {**state, "model_config": dict(state["model_config"])}
    del old["model_config"]["n_modes"], old["model_config"]["mode_weights"]
    restore_model(build("arnp", SMALL), old)
    with pytest.raises(CheckpointError, match="n_modes"):
        restore_model(build("arnp", {**SMALL, "n_modes": 2}), old)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")


def test_nan_loss_stops_and_keeps_last_good_checkpoint(split_tasks, tmp_path):
    m = build("arnp", SMALL)
    calls = {"n": 0}
    orig = m.decoder.forward

    def poisoned(*parts):
        calls["n"] += 1
        loc, scale = orig(*parts)
        if calls["n"] > 12:  # after the step-6 checkpoint (and its validation)
            loc = loc * float("nan")
        return loc, scale

    m.decoder.forward = poisoned
    with pytest.raises(TrainingDiverged, match="at step"):
        _fit(split_tasks, tmp_path / "run", model=m)
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert state["step"] == 6
    assert all(torch.isfinite(v).all() for v in state["state_dict"].values())


def _cv_reference(train, test):
    """Constant velocity (ego velocity at t0), Gaussian with per-horizon variance from train."""

    def pred(b):
        v = b.ego_state_t0[:, None, 2:4]  # [B, 1, 2]
        return v * b.lead[..., None]  # [B, Nt, 2]

    btr = train.batch(train.eval_pairs)
    var = ((pred(btr) - btr.yt) ** 2).mean(0)  # [Nt, 2]
    bte = test.batch(test.eval_pairs)
    mu = pred(bte)
    ll = torch.distributions.Normal(mu, var.sqrt()).log_prob(bte.yt).sum(-1)
    return bte, mu, float(-ll.mean())


@pytest.mark.slow
def test_arnp_learns_a_better_predictive_than_constant_velocity(tmp_path):
    s = simulate(n_scenarios=60, seed=11).with_split(seed=0)
    tc = TaskConfig(eval_t0_step_s=1.0)
    tr, va, te = (TaskSet(s.split(k), tc) for k in ("train", "val", "test"))
    m = build(
        "arnp",
        {
            "rnn_hidden": 32,
            "hidden": [64, 64],
            "decoder_hidden": [64, 64],
            "latent_dim": 32,
            "n_heads": 4,
        },
        seed=0,
    )
    cfg = FitConfig(steps=500, batch_size=16, lr=2e-3, val_every=50, log_every=25, val_tasks=128,
                    seed=0, num_threads=1)  # fmt: skip
    r = fit(m, tr, va, cfg, run_dir=tmp_path / "run", progress=False)
    m, _, _ = load_run(tmp_path / "run")  # the best validation checkpoint
    bte, cv_mu, cv_nll = _cv_reference(tr, te)
    p = predict(m, bte, 32, seed=0)
    nll = float(-log_likelihood(m, bte, prediction=p).mean())
    k = 29  # 3 s ahead
    lat = float((p.mean[:, k, 0] - bte.yt[:, k, 0]).abs().mean())
    lat_cv = float((cv_mu[:, k, 0] - bte.yt[:, k, 0]).abs().mean())
    assert math.isfinite(r.best_val_nll)
    # what 500 steps on 42 training scenarios learn is the predictive distribution: NLL 0.60
    # to 1.20 against constant velocity's 2.07 in float-level variants of the same run (the
    # decoder's first layer summed by blocks or on the concatenation; one torch thread or two;
    # t0 from the first full history or, since 2026-12-18, the first full context window:
    # 1.03 at one thread). The lateral error 3 s ahead is level with constant velocity's at
    # this size, within what those variants move it: 0.300 to 0.393 m against 0.330-0.333
    # (0.321 at one thread, 0.393 at two, the old start 0.368). So it is only held to that
    # level here, and the run pinned to one thread; the accuracy comparison is the study's
    assert nll < cv_nll - 0.5, (nll, cv_nll)
    assert lat < lat_cv + 0.1, (lat, lat_cv)


@pytest.mark.parametrize("objective", ["trace", "ml"])
def test_the_training_step_is_the_svi_step_of_pyro(split_tasks, objective):
    """fit's torch loop (the objective's differentiable loss, one ClippedAdam over the module)
    follows pyro.infer.SVI with Pyro's per-parameter ClippedAdam step for step: eq. 5
    (Trace_ELBO with the guide q(z | s_T)) and the default "ml" (TracePredictive, 8 particles,
    with the conditional prior as the guide)."""
    import pyro
    from pyro.infer import SVI, Trace_ELBO
    from pyro.optim import ClippedAdam

    from arnp_pyro.data import Normalizer
    from arnp_pyro.inference.svi import PerPointELBO, TracePredictive

    tr, _ = split_tasks
    big = 10**9
    k = 1 if objective == "trace" else 8
    cfg = FitConfig(steps=8, batch_size=4, lr=3e-3, lr_decay=0.99, clip_norm=0.5, val_every=big,
                    log_every=1, checkpoint_every=big, seed=3, kl_anneal_steps=4,
                    objective=objective, num_particles=k)  # fmt: skip
    ours = build("arnp", SMALL, seed=0)
    r = fit(ours, tr, None, cfg, progress=False)
    # fit's loop optimises the module's parameters and registers none (pyro.module per step was
    # a share of Pyro's overhead); SVI with Pyro's optimisers needs them registered, below
    assert len(pyro.get_param_store()) == 0 and ours.registers
    # the same steps by pyro.infer.SVI
    ref = build("arnp", SMALL, seed=0)
    ref.normalizer = Normalizer.fit(tr, seed=3)
    pyro.clear_param_store()
    pyro.set_rng_seed(3)
    gen = torch.Generator().manual_seed(3)
    if objective == "trace":
        guide, loss = ref.guide, Trace_ELBO(max_plate_nesting=2)
    else:
        guide = ref.prior_guide
        loss = TracePredictive(num_particles=k, vectorize_particles=True, max_plate_nesting=2)
    svi = SVI(ref.model, guide, ClippedAdam({"lr": 3e-3, "lrd": 0.99, "clip_norm": 0.5}),
              loss=PerPointELBO(loss))  # fmt: skip
    losses = []
    for step in range(8):
        batch = ref.normalizer.transform(tr.batch(tr.sample_pairs(4, gen)))
        ref.kl_beta = min(1.0, (step + 1) / 4)
        losses.append(svi.step(batch, ref.encode(batch)))
    assert len(pyro.get_param_store()) > 0  # SVI's steps registered the module's parameters
    assert [h["loss"] for h in r.history] == pytest.approx(losses, rel=1e-5, abs=1e-6)
    assert torch.allclose(_params(ours), _params(ref), atol=1e-6)
    assert not torch.allclose(_params(ours), _params(build("arnp", SMALL, seed=0)), atol=1e-3)


def test_one_factory_builds_every_runs_fit_config():
    """``fit_config_for`` is the factory; a job's run (``job_fit_config``) is it logging twice a
    validation where the interval divides, as the jobs' saved runs were written."""
    from arnp_pyro.experiments.common import job_fit_config
    from arnp_pyro.inference.svi import fit_config_for

    cfg = fit_config_for(1200, 3)
    assert (cfg.val_every, cfg.log_every, cfg.checkpoint_every, cfg.seed) == (200, 200, 200, 3)
    job = job_fit_config(1200, 32, 2e-3, 3)
    assert (job.val_every, job.log_every, job.batch_size, job.lr) == (200, 100, 32, 2e-3)
    assert job_fit_config(150, 16, 1e-3, 0).log_every == 25  # 25 does not halve: every 25
    assert fit_config_for(30, 0).val_every == 10 and fit_config_for(10**6, 0).val_every == 250


def test_a_saved_folder_is_read_part_by_part_and_split_as_in_memory(tmp_path, monkeypatch):
    """A saved folder without a split (``simulate_to``) is split from its scenarios table as
    ``split_where_missing`` splits the set in memory, and its train and val task sets are read
    part by part (the folder is never loaded whole: ``ScenarioSet.load`` is a mutant here) and
    equal the in-memory ones."""
    import torch

    from arnp_pyro.data import ScenarioSet, TaskConfig, TaskSet, simulate_to, split_where_missing
    from arnp_pyro.experiments.train import TrainSettings, _task_sets

    simulate_to(tmp_path / "sim", n_scenarios=30, seed=3, part=7)
    tc = TaskConfig()
    whole = split_where_missing(ScenarioSet.load(tmp_path / "sim"), 0, needs=("train", "val"))
    want = {k: TaskSet(whole.split(k), tc) for k in ("train", "val")}

    def refuse(*a, **k):
        raise AssertionError("the folder was loaded whole")

    monkeypatch.setattr(ScenarioSet, "load", refuse)
    got = dict(zip(("train", "val"), _task_sets(TrainSettings(data=str(tmp_path / "sim")), tc),
                   strict=True))  # fmt: skip
    for k in ("train", "val"):
        assert list(got[k].scenarios["scenario_id"]) == list(want[k].scenarios["scenario_id"])
        assert got[k].train_pairs == want[k].train_pairs
        b1, b2 = got[k].batch(got[k].train_pairs[:8]), want[k].batch(want[k].train_pairs[:8])
        assert torch.equal(b1.xc, b2.xc) and torch.equal(b1.yt, b2.yt)
