"""Sim-to-real reuses a simulator-trained model only for the same simulated data."""

from arnp_pyro.data import simulate
from arnp_pyro.experiments.sim2real import sim_to_real


def test_another_n_scenarios_trains_its_own_model(tmp_path):
    real = simulate(n_scenarios=12, seed=5).ego_only()
    kw = dict(steps=6, sizes=(0,), num_samples=4, eval_t0_step_s=0.5)
    a = sim_to_real(real, tmp_path, n_scenarios=40, **kw)  # enough crossings for a conformal factor
    b = sim_to_real(real, tmp_path, n_scenarios=14, **kw)
    runs = sorted(p.name for p in (tmp_path / "runs" / "sim2real").iterdir())
    assert runs == ["arnp-sim-i80-egoonly-n14-h3-H4", "arnp-sim-i80-egoonly-n40-h3-H4"]
    assert a["n_sim_scenarios"] == 40 and b["n_sim_scenarios"] == 14
    assert a["sim"]["nll_per_point"] != b["sim"]["nll_per_point"]
    again = sim_to_real(real, tmp_path, n_scenarios=40, **kw)  # reused: the same numbers
    assert again["sim"] == a["sim"]
    # the spread fitted on the simulated validation crossings moves the intervals, not the
    # means: the same errors, another likelihood, and a row of the zero-shot curve
    sc = a["sim_manoeuvre_scaled"]
    assert a["curves"]["0"]["sim, spread fitted on simulated crossings"] == sc
    for h, v in a["sim"]["lateral_rmse"].items():
        assert abs(sc["lateral_rmse"][h] - v) < 1e-5
    assert sc["nll_per_point"] != a["sim"]["nll_per_point"]
    lo, hi = sc["coverage_90_3s_ci95"]
    assert 0.0 <= lo <= sc["coverage_90_3s"] <= hi <= 1.0


def test_model_and_simulator_settings_name_their_runs(tmp_path):
    from arnp_pyro.inference.checkpoint import load_run

    real = simulate(n_scenarios=12, seed=5).ego_only()
    kw = dict(n_scenarios=12, steps=6, sizes=(0,), num_samples=4, eval_t0_step_s=2.0)
    plain = sim_to_real(real, tmp_path, **kw)
    s = sim_to_real(
        real, tmp_path, model_config={"latent": False}, sim_config={"p_abort": 0.0}, **kw
    )
    runs = sorted(p.name for p in (tmp_path / "runs" / "sim2real").iterdir())
    assert len(runs) == 2 and "arnp-sim-i80-egoonly-n12-h3-H4" in runs
    other = next(r for r in runs if r != "arnp-sim-i80-egoonly-n12-h3-H4")
    assert other.startswith("arnp-") and "-sim-i80-egoonly-n12-" in other
    assert not load_run(tmp_path / "runs" / "sim2real" / other)[0].has_latent
    assert len(list((tmp_path / "data").iterdir())) == 2  # its own simulated set
    assert s["model_config"] == {"latent": False} and s["sim_config"] == {"p_abort": 0.0}
    assert s["sim"]["nll_per_point"] != plain["sim"]["nll_per_point"]
    for r in (plain["sim"], s["sim"]):
        lo, hi = r["coverage_90_3s_ci95"]
        assert 0.0 <= lo <= r["coverage_90_3s"] <= hi <= 1.0


def test_bad_sim_to_real_settings_are_refused_before_training(tmp_path):
    import pytest

    from arnp_pyro.experiments.reproduce import ReproduceConfig, reproduce

    bad = (
        ({"sim2real_model_config": {"latnt": False}}, "sim2real_model_config.*latnt"),
        ({"sim2real_sim_config": {"p_abrt": 0.0}}, "sim2real_sim_config.*p_abrt"),
        ({"sim2real_model": "nope"}, "sim2real_model 'nope'"),
        ({"sim2real_fit_config": {"lr_dcay": 0.9}}, "sim2real_fit_config.*lr_dcay"),
        ({"sim2real_fit_config": {"lr_decay": 2.0}}, "sim2real_fit_config.*lr_decay"),
        ({"sim2real_fit_config": {"steps": 5}}, "sim2real_fit_config: steps"),
    )
    for kw, msg in bad:
        cfg = ReproduceConfig(quick=True, sim2real=True, **kw)
        with pytest.raises(ValueError, match=msg):
            reproduce(cfg, tmp_path / "out", progress=False)
        assert not (tmp_path / "out").exists()


def test_training_settings_name_their_runs_and_reach_the_fit(tmp_path):
    from arnp_pyro.inference.checkpoint import load_run

    real = simulate(n_scenarios=12, seed=5).ego_only()
    kw = dict(n_scenarios=12, steps=6, sizes=(0, 4), num_samples=4, eval_t0_step_s=2.0)
    plain = sim_to_real(real, tmp_path, finetune_steps=4, **kw)
    dec = sim_to_real(real, tmp_path, finetune_steps=4, fit_config={"lr_decay": 0.5}, **kw)
    runs = sorted(p.name for p in (tmp_path / "runs" / "sim2real").iterdir())
    assert len(runs) == 6, runs  # sim, finetune and real-only models of each: none reused
    own = [r for r in runs if "-fit" in r]
    assert len(own) == 3 and {r.split("-")[1] for r in own} == {"sim", "finetune", "real"}
    for r in own:
        cfg = load_run(tmp_path / "runs" / "sim2real" / r)[2]["fit_config"]
        assert cfg["lr_decay"] == (1.0 if "-finetune-" in r else 0.5)
    assert dec["fit_config"] == {"lr_decay": 0.5} and plain["fit_config"] == {}
    # a learning rate halved at every step barely moves the weights: another model
    assert dec["sim"]["nll_per_point"] != plain["sim"]["nll_per_point"]
