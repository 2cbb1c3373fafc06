"""The learning-curve job on a toy budget: nested training sets, one seed above the threshold,
every result saved as made and read back on a rerun (which trains only what is new), the
table, the paired comparisons per seed, the report and its figure."""

from __future__ import annotations

import json
import os

import pytest
import torch

from arnp_pyro.data import ScenarioSet
from arnp_pyro.experiments.learning_curve import (
    LearningCurveConfig,
    curve_jobs,
    learning_curve,
    steps_for,
)

KW = dict(models=("arnp", "blr", "cv"), seeds=(0, 1), one_seed_above=8, min_steps=4,
          max_steps=8, steps_per_scenario=0.5, n_val=6, n_test=8, num_samples=4,
          eval_t0_step_s=2.0, threads=1)  # fmt: skip


def test_jobs_and_budgets():
    cfg = LearningCurveConfig(sizes=(8, 16), **KW)
    keys = [j["key"] for j in curve_jobs(cfg)]
    assert "arnp-n8-s1" in keys and "arnp-n16-s0" in keys and "arnp-n16-s1" not in keys
    assert len(keys) == 3 * 2 + 3 * 1
    assert steps_for(cfg, 8) == 4 and steps_for(cfg, 16) == 8 and steps_for(cfg, 1000) == 8
    with pytest.raises(ValueError, match="sizes"):
        LearningCurveConfig(sizes=(0,), **KW)


def test_the_curve_grows_over_sittings(tmp_path):
    torch.manual_seed(0)
    first = learning_curve(LearningCurveConfig(sizes=(8,), **KW), tmp_path, progress=False)
    assert set(first["table"]) == {"arnp", "blr", "cv"}
    assert first["table"]["arnp"]["8"]["rmse3_all"]["n"] == 2  # two seeds
    saved = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "results").iterdir()}
    doc = learning_curve(LearningCurveConfig(sizes=(8, 16), **KW), tmp_path, progress=False)
    again = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "results").iterdir()}
    assert all(again[k] == v for k, v in saved.items())  # nothing trained twice
    assert len(again) == 9
    assert doc["table"]["arnp"]["16"]["rmse3_all"]["n"] == 1
    r = json.loads((tmp_path / "results" / "arnp-n16-s0.json").read_text())
    assert r["steps_budget"] == 8 and r["predict_seconds"] >= 0
    assert r["scores"]["all"]["lateral_rmse"]["3"] > 0
    small = ScenarioSet.load(tmp_path / "data" / "train-n8-s0").scenarios["scenario_id"]
    big = ScenarioSet.load(tmp_path / "data" / "train-n16-s0").scenarios["scenario_id"]
    assert list(big[:8]) == list(small)  # nested training sets
    # paired per seed: at the largest size, and at every size from one_seed_above (8) on
    got = {(r["size"], r["against"], r["seed"]) for r in doc["paired"]}
    assert got == {(n, m, s) for m in ("blr", "cv") for n, s in ((8, 0), (8, 1), (16, 0))}
    p = doc["paired"][-1]
    assert "all_3" in p and p["all_3"]["ci95"][0] <= p["all_3"]["ci95"][1]
    text = (tmp_path / "learning_curve.md").read_text()
    assert "| arnp | 16 | 1 |" in text and "| 8 | blr | 1 |" in text and "| 16 | blr | 0 |" in text
    assert (tmp_path / "learning_curve.png").stat().st_size > 10_000


def test_the_worker_count_does_not_change_the_results(tmp_path):
    """Every job seeds itself: one process and two workers give the same scores, job by job
    (a sampling stream carried from one job of a process to its next fails this)."""
    cfg = dict(sizes=(8,), **KW)
    one = learning_curve(LearningCurveConfig(**cfg), tmp_path / "one", progress=False)
    two = learning_curve(LearningCurveConfig(workers=2, **cfg), tmp_path / "two", progress=False)
    files = sorted(p.name for p in (tmp_path / "one" / "results").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "two" / "results").iterdir())
    assert len(files) == 6
    for name in files:
        a = json.loads((tmp_path / "one" / "results" / name).read_text())
        b = json.loads((tmp_path / "two" / "results" / name).read_text())
        assert a["scores"] == b["scores"], name
    assert one["table"]["arnp"]["8"]["nll_all"] == two["table"]["arnp"]["8"]["nll_all"]
    assert two["config"]["workers"] == 2


def test_each_task_set_is_built_once_per_process(tmp_path, monkeypatch):
    """The validation, test and each size's training task set are built once in a process,
    whatever the number of models and seeds that train on them."""
    import arnp_pyro.experiments.learning_curve as lc

    built = []
    real = lc.TaskSet
    monkeypatch.setattr(lc, "TaskSet", lambda path, *a: built.append(path.name) or real(path, *a))
    kw = {**KW, "models": ("blr", "cv")}
    lc.learning_curve(LearningCurveConfig(sizes=(8,), **kw), tmp_path, progress=False)
    assert sorted(built) == ["test-n8-s2000", "train-n8-s0", "val-n6-s1000"]


def test_the_report_collects_each_runs_forecasts_once(tmp_path, monkeypatch):
    """The paired comparisons against every other model (here the three floors) share ARNP's
    test forecasts: a report over saved results reads each run's saved predictive means and
    predicts nothing again; without them (results saved before they were kept) it collects
    each run's forecasts once, and both give the same comparisons."""
    import shutil

    import arnp_pyro.experiments.learning_curve as lc

    kw = {**KW, "models": ("arnp", "blr", "rkhs", "cv"), "seeds": (0,)}
    first = lc.learning_curve(LearningCurveConfig(sizes=(8,), **kw), tmp_path, progress=False)
    assert sorted(p.name for p in (tmp_path / "means").iterdir()) == [
        f"{m}-n8-s0.pt" for m in ("arnp", "blr", "cv", "rkhs")
    ]
    seen = []
    real = lc.collect
    monkeypatch.setattr(lc, "collect", lambda model, *a: seen.append(model.name) or real(model, *a))
    doc = lc.learning_curve(LearningCurveConfig(sizes=(8,), **kw), tmp_path, progress=False)
    assert [r["against"] for r in doc["paired"]] == ["blr", "rkhs", "cv"]
    assert seen == [] and doc["paired"] == first["paired"]
    shutil.rmtree(tmp_path / "means")
    again = lc.learning_curve(LearningCurveConfig(sizes=(8,), **kw), tmp_path, progress=False)
    assert sorted(seen) == ["arnp", "blr", "cv", "rkhs"]
    assert again["paired"] == first["paired"]


def test_a_curve_on_a_data_set_of_its_own(tmp_path, monkeypatch):
    """Data mode (``--data``): the set's own validation and test splits, nested training sets
    drawn from its training split, a rerun with a new size cut from the saved pool without
    reading the data again; a size above the training split, or another data set in the same
    folder, refused."""
    import arnp_pyro.experiments.learning_curve as lc
    from arnp_pyro.data import simulate

    simulate(n_scenarios=20, seed=3).with_split(seed=0).save(tmp_path / "set")
    kw = {**KW, "models": ("blr", "cv"), "seeds": (0,), "data": str(tmp_path / "set")}
    out = tmp_path / "curve"
    doc = lc.learning_curve(LearningCurveConfig(sizes=(4, 8), **kw), out, progress=False)
    assert doc["table"]["blr"]["8"]["rmse3_all"]["n"] == 1
    d = out / "data"
    train = set(ScenarioSet.load(d / "train-real").scenarios["scenario_id"])
    small = list(ScenarioSet.load(d / "train-n4-real").scenarios["scenario_id"])
    big = list(ScenarioSet.load(d / "train-n8-real").scenarios["scenario_id"])
    assert big[:4] == small and set(big) <= train and len(train) == 14
    test = set(ScenarioSet.load(d / "test-real").scenarios["scenario_id"])
    assert not test & train and (ScenarioSet.load(d / "val-real").scenarios["split"] == "val").all()
    monkeypatch.setattr(lc, "load_data", lambda *a: pytest.fail("the data was read again"))
    monkeypatch.chdir(tmp_path)  # the same set named by a relative path is the same set
    again = {**kw, "data": os.path.relpath(tmp_path / "set")}
    lc.learning_curve(LearningCurveConfig(sizes=(4, 8, 12), **again), out, progress=False)
    assert list(ScenarioSet.load(d / "train-n12-real").scenarios["scenario_id"])[:8] == big
    with pytest.raises(ValueError, match="--sizes: 15 is more than the 14 training"):
        lc.learning_curve(LearningCurveConfig(sizes=(15,), **kw), out, progress=False)
    with pytest.raises(ValueError, match="holds the curve of"):
        lc.learning_curve(LearningCurveConfig(sizes=(4,), **{**kw, "data": "other"}), out,
                          progress=False)  # fmt: skip
