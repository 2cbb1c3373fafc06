"""The main job end to end on a tiny setting: report, metrics.json schema, figures, reuse."""

import json
from dataclasses import replace

import pytest

from arnp_pyro.experiments.reproduce import ReproduceConfig, reproduce

REQUIRED = (
    "lateral_mean_error",
    "lateral_error_std",
    "lateral_mae",
    "lateral_rmse",
    "nll",
    "crps_lateral",
    "coverage_50",
    "coverage_90",
    "n",
)


def test_reproduce_tiny(tmp_path):
    cfg = ReproduceConfig(
        quick=True,
        n_scenarios=24,
        steps=12,
        models=("arnp", "cv"),
        protocols=("causal", "paper"),
        data_efficiency=(10,),
        data_efficiency_models=("cv",),
        data_efficiency_steps=5,
        few_shot_points=(0, 5),
        few_shot_models=("arnp",),
        num_samples=4,
        eval_t0_step_s=2.0,
    )
    m = reproduce(cfg, tmp_path / "out", progress=False)
    on_disk = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert on_disk["schema_version"] == 2
    assert set(on_disk["data"]["kinds"]) <= {"left", "right", "keep"}
    for protocol in ("paper", "causal"):
        models = on_disk["protocols"][protocol]["models"]
        assert set(models) == {"arnp", "cv"}
        for r in models.values():
            for h in ("1", "2", "3", "4"):
                assert all(k in r["per_horizon"][h] for k in REQUIRED)
            assert r["calibration"]["before"] and r["calibration"]["isotonic"]
            phases = r["per_phase"]
            assert {"crossing", "before", "after"} <= set(phases)
            assert all(k in phases["crossing"]["per_horizon"]["3"] for k in REQUIRED)
            # lane keeping is evaluated under causal only (paper presupposes a target lane)
            assert "keep" not in phases or protocol == "causal"
            n = {g: phases[g]["trajectory"]["n_tasks"] for g in ("crossing", "before", "after")}
            n_all = r["trajectory"]["n_tasks"]
            assert (
                sum(n.values()) + phases.get("keep", {}).get("trajectory", {}).get("n_tasks", 0)
                == n_all
            )
    assert on_disk["few_shot"]["models"]["arnp"].keys() == {"0", "5"}
    report = (tmp_path / "out" / "report.md").read_text()
    # the quick setting says what it ran and where the full job's answer is
    assert "**The quick setting**" in report and "24 simulated scenarios, 12 SVI steps" in report
    assert "1000 scenarios, 3000 steps" in report and "learning curve" in report
    assert "Table I layout" in report and "| arnp | mu |" in report
    assert "Main table: the manoeuvre" in report and "By manoeuvre phase" in report
    stages = m["stage_seconds"]  # where the wall time went, each step named
    assert set(stages) >= {"data", "train_and_evaluate", "paired", "few_shot_and_figures"}
    assert sum(stages.values()) <= m["seconds"] + 0.5 and "train and evaluate" in report
    assert report.index("**Protocol `causal`**") < report.index("**Protocol `paper`**")
    pb = on_disk["protocols"]["causal"]["paired_bootstrap"]
    for v in pb.values():  # ARNP against the only other model, cv
        assert v["against"] == "cv" and v["ci95"][0] <= v["difference"] <= v["ci95"][1]
    assert pb and "paired bootstrap over test scenarios" in report
    it = on_disk["protocols"]["causal"]["intent"]  # every model, causal only (no target lane)
    assert set(it) == {"arnp", "cv"} and "intent" not in on_disk["protocols"]["paper"]
    assert all(0.0 <= v["mass_correct"] <= 1.0 for v in it.values())
    assert "### Intent: forecasts at t0 = -2 s" in report
    assert (tmp_path / "out" / "figures" / "causal_intent.png").stat().st_size > 5_000
    figs = list((tmp_path / "out" / "figures").glob("*.png"))
    assert any("pit_ecdf_arnp" in f.name for f in figs) and len(figs) >= 8
    for protocol in ("causal", "paper"):
        for name in ("error_by_phase", "fan_charts_time"):
            assert f"{protocol}_{name}.png" in m["figures"][protocol]
            assert (tmp_path / "out" / "figures" / f"{protocol}_{name}.png").stat().st_size > 5_000
    assert "Figure: `causal_intent.png`" in report and "## Figures" in report
    # a second call reuses the trained runs and gives the same numbers; without figures it
    # gives the same paired comparisons and intent summaries, draws no figure and names none
    figdir = tmp_path / "out" / "figures"
    drawn = {f.name: f.stat().st_mtime_ns for f in figdir.iterdir()}
    m2 = reproduce(replace(cfg, figures=False), tmp_path / "out", progress=False)
    a = m["protocols"]["paper"]["models"]["arnp"]
    b = m2["protocols"]["paper"]["models"]["arnp"]
    assert b["training"]["reused"] is True
    assert a["per_horizon"] == b["per_horizon"]
    again = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert again["figures"] == {}
    for protocol in ("causal", "paper"):
        for key in ("paired_bootstrap", "paired_bootstrap_all", "intent"):
            assert again["protocols"][protocol].get(key) == on_disk["protocols"][protocol].get(key)
    assert again["protocols"]["causal"]["intent"]
    assert {f.name: f.stat().st_mtime_ns for f in figdir.iterdir()} == drawn
    report2 = (tmp_path / "out" / "report.md").read_text()
    from arnp_pyro.experiments.reproduce import PROFILES
    from arnp_pyro.experiments.reproduce_report import setting_note

    full = ReproduceConfig(n_scenarios=24).resolved()
    assert setting_note(full, PROFILES["full"]) == ""  # the full size is no smoke run
    assert "### Intent: forecasts at t0 = -2 s" in report2 and "intent.png" not in report2
    assert "## Figures" not in report2 and ".png" not in report2
    # a run cut off before fit returned (no "completed" in its config) is resumed, not reused
    run = tmp_path / "out" / "runs" / "paper" / "arnp"
    saved = json.loads((run / "config.json").read_text())
    assert saved["completed"] is True
    del saved["completed"]
    (run / "config.json").write_text(json.dumps(saved))
    m3 = reproduce(cfg, tmp_path / "out", progress=False)
    c = m3["protocols"]["paper"]["models"]["arnp"]
    assert c["training"]["reused"] is False
    assert json.loads((run / "config.json").read_text())["completed"] is True
    assert c["per_horizon"] == a["per_horizon"]


_CLOCK = ("seconds", "per_second", "figures", "created")


def _without_times(o):
    """``o`` without its wall-clock entries (seconds, rates, date) and its output paths."""
    if isinstance(o, dict):
        return {k: _without_times(v) for k, v in o.items() if not any(w in k for w in _CLOCK)}
    if isinstance(o, list):
        return [_without_times(v) for v in o]
    return o


def test_two_workers_give_the_numbers_of_one(tmp_path):
    """Every training and evaluation seeds itself: one process and two workers write the same
    metrics (wall-clock times aside) at the same torch threads per job, the data-efficiency
    curve included."""
    kw = dict(quick=True, n_scenarios=16, steps=6, models=("arnp", "cv"), protocols=("causal",),
              data_efficiency=(6, 10), data_efficiency_models=("arnp",),
              data_efficiency_steps=4, few_shot_points=(0,), few_shot_models=("arnp",),
              num_samples=4, eval_t0_step_s=2.0, threads=1, figures=False)  # fmt: skip
    one = reproduce(ReproduceConfig(**kw), tmp_path / "one", progress=False)
    # the two workers draw the figures too (each protocol's in a worker, from its cache)
    kw2 = {**kw, "figures": True, "workers": 2}
    two = reproduce(ReproduceConfig(**kw2), tmp_path / "two", progress=False)
    assert two["config"]["workers"] == 2
    figs = two["figures"]["causal"]
    assert {"causal_error_by_phase.png", "causal_pit_ecdf_arnp.png", "causal_intent.png"} <= set(
        figs
    )
    assert all((tmp_path / "two" / "figures" / f).stat().st_size > 5_000 for f in figs)
    a, b = _without_times(one), _without_times(two)
    a["config"].pop("workers"), b["config"].pop("workers")  # (figures: a clock key, gone)
    assert a["data_efficiency"]["models"]["arnp"].keys() == {"6", "10"}
    assert a == b


def test_the_task_sets_are_built_once_per_protocol(tmp_path, monkeypatch):
    """In one process the normaliser, the trainings, the data-efficiency curve and the few-shot
    evaluation share one build of each protocol's task sets."""
    import arnp_pyro.experiments.reproduce as rep

    calls = []
    real = rep.task_sets
    monkeypatch.setattr(rep, "task_sets", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    kw = dict(quick=True, n_scenarios=16, steps=4, models=("arnp", "cv"),
              protocols=("causal", "causal-ego"), data_efficiency=(6,),
              data_efficiency_models=("cv",), data_efficiency_steps=4, few_shot_points=(0,),
              few_shot_models=("arnp",), num_samples=4, eval_t0_step_s=2.0, threads=1,
              figures=False)  # fmt: skip
    m = reproduce(ReproduceConfig(**kw), tmp_path, progress=False)
    assert sorted(calls) == ["causal", "causal-ego"]
    assert m["few_shot"]["models"]["arnp"]["0"]["ade"] > 0


def test_the_profiles_model_settings_reach_the_fit_under_a_tuned_file(tmp_path):
    """The quick profile's model settings (RKHS's inducing points) are those the run is fitted
    with and the report names; a tuned.json's model settings go over them."""
    from arnp_pyro.experiments.reproduce import PROFILES

    assert PROFILES["quick"]["model_settings"] == {"rkhs": {"max_exact": 1000}}
    tuned = tmp_path / "tuned.json"
    tuned.write_text(json.dumps({"models": {"rkhs": {"model": {"lambdas": [0.1, 1.0]}}}}))
    kw = dict(quick=True, n_scenarios=16, models=("rkhs",), protocols=("causal",),
              data_efficiency=(6,), data_efficiency_models=("rkhs",), few_shot_points=(0,),
              few_shot_models=(), num_samples=4, eval_t0_step_s=2.0, threads=1, figures=False,
              model_settings={"rkhs": {"max_exact": 40, "lambdas": [1.0]}})  # fmt: skip
    out = tmp_path / "out"
    reproduce(ReproduceConfig(tuned=str(tuned), **kw), out, progress=False)
    main = json.loads((out / "runs" / "causal" / "rkhs" / "config.json").read_text())
    assert main["model_config"]["max_exact"] == 40  # the profile's setting
    assert main["model_config"]["lambdas"] == [0.1, 1.0]  # the tuned file's, over it
    curve = json.loads((out / "runs" / "data_efficiency" / "rkhs-6" / "config.json").read_text())
    assert curve["model_config"]["max_exact"] == 40
    report = (out / "report.md").read_text()
    assert "model settings rkhs max_exact=40, rkhs lambdas=[1.0]" in report


def test_model_settings_of_an_unknown_model_or_key_are_refused_before_any_work(tmp_path):
    for bad, msg in (({"nomodel": {}}, "'nomodel' is not a registered model"),
                     ({"rkhs": {"bogus": 1}}, r"model_settings\['rkhs'\]: RKHSConfig: unknown"),
                     ({"rkhs": 3}, "a JSON object of its settings")):  # fmt: skip
        with pytest.raises(ValueError, match=msg):
            reproduce(ReproduceConfig(quick=True, model_settings=bad), tmp_path / "o")
    assert not (tmp_path / "o").exists()  # nothing simulated, nothing written
