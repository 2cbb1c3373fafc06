"""The forecasting API (``arnp_pyro.load_run``): a run's forecasts as a DataTree, its
calibrations, and the same forecast as a plain ``pyro.infer.Predictive``."""

import numpy as np
import pyro
import pytest
import torch

import arnp_pyro
from arnp_pyro.data import TaskSet, load_any, simulate
from arnp_pyro.inference import FitConfig, fit
from arnp_pyro.inference.evaluate import collect
from arnp_pyro.inference.metrics import pit_values
from arnp_pyro.models import build

SMALL = {"rnn_hidden": 8, "hidden": [16, 16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A set written without a split (as ``arnp simulate`` writes one) and a short run on it."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("forecast")
    data = root / "sim"
    simulate(n_scenarios=24, seed=3).save(data)
    sset = load_any(data)
    m = build("arnp", SMALL, seed=0)
    cfg = FitConfig(steps=30, batch_size=8, val_every=15, checkpoint_every=15, log_every=15,
                    val_tasks=8, val_samples=2, seed=0, num_threads=1)  # fmt: skip
    tr, va = TaskSet(sset.split("train")), TaskSet(sset.split("val"))
    info = {"data": str(data), "seed": 0}
    fit(m, tr, va, cfg, run_dir=root / "run", progress=False, run_info=info)
    pyro.clear_param_store()
    return root / "run", data


def test_a_set_without_split_gets_one_on_load_and_says_so(run):
    _, data = run
    s = load_any(data)
    assert set(s.scenarios["split"]) == {"train", "val", "test"}
    assert "assigned: by scenario, seed 0" in repr(s)
    n = s.scenarios["split"].value_counts()
    assert f"splits train {n['train']} / val {n['val']} / test {n['test']} (" in repr(s)
    assert len(s.split("train")) > 0
    bare = load_any(data, split_seed=None)
    assert set(bare.scenarios["split"]) == {""} and "no split" in repr(bare)
    assert "assigned:" not in repr(s.with_split(seed=1))


def test_predict_is_a_datatree_of_every_forecast_with_scenario_t0_and_lead(run):
    path, data = run
    forecast = arnp_pyro.load_run(path)
    dt = forecast.predict(split="test", num_samples=8, seed=0)  # data from config.json
    pp, obs = dt["posterior_predictive"], dt["observed_data"]
    assert pp["lateral"].dims == ("chain", "draw", "forecast", "lead")
    assert obs["longitudinal"].dims == ("forecast", "lead")
    # the same forecasts as the library's own collect, NaN past a scenario's end
    tasks = TaskSet(load_any(data).split("test"), forecast.task_config)
    f = collect(forecast.model, tasks, 8, 0)
    assert list(pp["scenario"].values) == [str(s) for s in f.scenario]
    np.testing.assert_allclose(pp["t0"].values, f.t0.numpy())
    np.testing.assert_allclose(pp["lead"].values, f.lead[0].numpy(), atol=1e-6)
    want = np.where(f.mask.numpy()[None], f.samples[..., 0].numpy(), np.nan)
    np.testing.assert_allclose(pp["lateral"].values[0], want)
    assert np.array_equal(obs["valid"].values, f.mask.numpy())
    assert dt.attrs["calibration"] == "None" and dt.attrs["split"] == "test"
    with pytest.raises(ValueError, match="calibration must be one of"):
        forecast.predict(calibration="platt")


def test_calibrations_are_fitted_on_validation_and_keep_the_mean(run):
    path, data = run
    forecast = arnp_pyro.load_run(path)
    val = forecast.forecasts(split="val", num_samples=64, seed=0)
    for method in ("scaled", "conformal"):
        after = forecast.calibrate(val, method, num_samples=64, seed=0)
        torch.testing.assert_close(after.loc.mean(0), val.loc.mean(0))  # the mean stays
        assert not torch.allclose(after.scale, val.scale)
    # conformal on its own calibration forecasts: at least the level, per target time and axis
    conf = forecast.calibrate(val, "conformal", num_samples=64, seed=0)
    covered = (pit_values(conf.loc, conf.scale, conf.y) - 0.5).abs() <= 0.45  # [B, Nt, d]
    n = val.mask.sum(0)
    share = (covered & val.mask[..., None]).sum(0) / n[:, None]
    assert bool((share[n > 10] >= 0.9 - 1e-6).all())


def test_isotonic_draws_follow_the_recalibrated_cdf(run):
    """The recalibrated CDF iso(F(y)) covers the validation outcomes at the nominal level
    (the untrained model's F does not), and the draws follow that CDF."""
    from arnp_pyro.inference.forecast import fit_isotonic, isotonic_draws

    forecast = arnp_pyro.load_run(run[0])
    val = forecast.forecasts(split="val", num_samples=64, seed=0)
    iso = fit_isotonic(val)
    pit = pit_values(val.loc, val.scale, val.y)  # [B, Nt, d]
    cal = torch.stack(
        [torch.as_tensor(np.stack([iso.transform((j, a), pit[:, j, a].numpy())
                                   for a in range(pit.shape[2])], -1))
         for j in range(pit.shape[1])], 1,
    ).to(pit)  # fmt: skip
    m = val.mask
    before = ((pit - 0.5).abs() <= 0.45)[m].float().mean(0)
    after = ((cal - 0.5).abs() <= 0.45)[m].float().mean(0)
    assert bool(((after - 0.9).abs() < 0.03).all()), after
    assert float((before - 0.9).abs().max()) > 0.05, before  # there was something to fix
    draws = isotonic_draws(val, iso, seed=0).samples  # [S, B, Nt, d]
    emp = (draws <= val.y[None]).double().mean(0)  # the draws' CDF at the outcome
    err = (emp - cal)[m]
    assert float(err.mean().abs()) < 0.01 and float(err.abs().mean()) < 0.06


def test_predictive_conditions_on_the_context_only_and_matches_predict(run):
    path, data = run
    forecast = arnp_pyro.load_run(path)
    tasks = forecast.tasks(split="test")
    batch = tasks.batch(tasks.eval_pairs[:6])
    pred = forecast.predictive(num_samples=4000)
    pyro.set_rng_seed(0)
    a = pred(batch)["forecast"]  # [S, B, Nt, d] metres
    # counterfactual: other targets, the same draws (the guide is q(z | s_C))
    moved = type(batch)(**{**batch.__dict__, "yt": batch.yt + 3.0})
    pyro.set_rng_seed(0)
    torch.testing.assert_close(pred(moved)["forecast"], a)
    # the same predictive as inference.predict (different draws: compare moments)
    from arnp_pyro.inference import predict

    p = predict(forecast.model, batch, 4000, seed=1)
    m = batch.mask_t
    sd = p.std[m]
    assert float(((a.mean(0)[m] - p.mean[m]).abs() / sd).max()) < 0.2
    assert float((a.std(0)[m] / sd - 1).abs().max()) < 0.1
    # the mutant the issue met: the model and its posterior guide on the batch as it is
    naive = pyro.infer.Predictive(forecast.model.model, guide=forecast.model.guide, num_samples=4)
    nb = forecast.model.normalizer.transform(batch)
    out = naive(nb)["y"]
    assert torch.equal(out[0], nb.yt)  # it returns the targets it was given


def test_point_forecasts_are_collects_tasks_with_its_means_in_its_order(run):
    """point_forecasts (the saved means of a learning curve's run) gives the tasks of collect,
    in collect's order, batch by batch, with the means as the only component; the paired
    comparison of two such forecasts is that of the forecasts themselves."""
    from arnp_pyro.inference.compare import paired_bootstrap
    from arnp_pyro.inference.evaluate import point_forecasts

    path, data = run
    forecast = arnp_pyro.load_run(path)
    tasks = TaskSet(load_any(data).split("test"), forecast.task_config)
    f = collect(forecast.model, tasks, 8, 0, batch_size=5)
    g = collect(forecast.model, tasks, 8, 1, batch_size=5)
    assert len(tasks.eval_pairs) > 5  # several batches
    p = point_forecasts(tasks, f.loc.mean(0), batch_size=3)
    assert torch.equal(p.loc[0], f.loc.mean(0)) and torch.equal(p.samples[0], f.loc.mean(0))
    assert torch.equal(p.y, f.y) and torch.equal(p.mask, f.mask) and torch.equal(p.lead, f.lead)
    assert p.scenario == f.scenario and p.phase == f.phase and p.kind == f.kind
    assert torch.equal(p.t0, f.t0)
    q = point_forecasts(tasks, g.loc.mean(0))
    assert paired_bootstrap(p, q, 3.0) == paired_bootstrap(f, g, 3.0)
    with pytest.raises(ValueError, match="means for"):
        point_forecasts(tasks, f.loc.mean(0)[:-1])
    # the tasks' side taken from forecasts of the same tasks, not batched again
    r = point_forecasts(tasks, g.loc.mean(0), like=p)
    assert torch.equal(r.loc, q.loc) and torch.equal(r.y, q.y) and r.scenario == q.scenario
    assert paired_bootstrap(p, r, 3.0) == paired_bootstrap(f, g, 3.0)
    with pytest.raises(ValueError, match="means .* for targets"):
        point_forecasts(tasks, g.loc.mean(0)[:-1], like=p)
