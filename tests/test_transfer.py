"""The transfer job (``arnp transfer``): every variant trained once, fine-tunings from their
pretraining, the pooled scores and paired differences, and a rerun that trains nothing."""

import json

import numpy as np
import pytest
import torch

from arnp_pyro.cli import main
from arnp_pyro.data import simulate
from arnp_pyro.experiments import transfer as tj
from arnp_pyro.experiments.transfer import TransferConfig, concat_forecasts
from arnp_pyro.inference.conditional import manoeuvre_scores as group_scores
from arnp_pyro.inference.evaluate import Forecasts


def _forecasts(n: int, sd_true: float, sd_pred: float, phase: str, seed: int) -> Forecasts:
    """``n`` one-step forecasts at 3 s, each its own scenario: outcomes N(0, sd_true), the
    predictive N(0, sd_pred) (one component)."""
    g = torch.Generator().manual_seed(seed)
    y = torch.randn(n, 1, 2, generator=g) * sd_true
    loc = torch.zeros(1, n, 1, 2)
    scale = torch.full((1, n, 1, 2), sd_pred)
    return Forecasts(loc, scale, loc.clone(), y, torch.ones(n, 1, dtype=torch.bool),
                     torch.full((n, 1), 3.0), [f"{phase}{i}" for i in range(n)], None,
                     [phase] * n, ["keep" if phase == "keep" else "left"] * n)  # fmt: skip


def test_group_scores_split_crossings_from_keeps_and_count_them():
    keep = _forecasts(4000, 1.0, 1.0, "keep", 0)  # calibrated
    cross = _forecasts(2000, 2.0, 1.0, "crossing", 1)  # too narrow by half
    got = group_scores(concat_forecasts([keep, cross]))
    assert got["keep"]["coverage_90"] == pytest.approx(0.90, abs=0.015)
    # a central 90 % interval of N(0, 1) holds |y| <= 1.645: for y ~ N(0, 4), 0.59 of them
    assert got["crossing"]["coverage_90"] == pytest.approx(0.59, abs=0.03)
    assert got["all"]["n_forecasts"] == 6000
    assert got["crossing"]["n_scenarios"] == 2000
    lo, hi = got["crossing"]["coverage_90_ci95"]
    assert lo < got["crossing"]["coverage_90"] < hi
    assert got["crossing"]["lateral_rmse"] == pytest.approx(2.0, rel=0.05)


def test_pooled_seeds_resample_a_scenario_with_every_seed():
    a = _forecasts(50, 1.0, 1.0, "keep", 0)
    both = concat_forecasts([a, a])
    assert both.scenario == a.scenario * 2
    one, two = group_scores(a)["keep"], group_scores(both)["keep"]
    assert two["n_scenarios"] == one["n_scenarios"] == 50
    assert two["n_forecasts"] == 100
    assert two["coverage_90_ci95"] == pytest.approx(one["coverage_90_ci95"], abs=0.02)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    p = tmp_path_factory.mktemp("site") / "real"
    simulate(n_scenarios=30, seed=5, regime="us101", lane_width=3.4, keep_fraction=0.5).with_split(
        seed=0
    ).save(p)
    return p


def _cfg(site, **kw):
    base = dict(data=str(site), models=("arnp",), floors=("cv", "blr"), seeds=(0,),
                pretrain_sizes=(12,), steps=10, finetune_steps=10, fit_trials=1, fit_scenarios=10,
                num_samples=4, batch_size=4)  # fmt: skip
    return TransferConfig(**{**base, **kw})


def test_transfer_trains_each_variant_once_and_reports_them(site, tmp_path, monkeypatch):
    out = tmp_path / "t"
    sim_cache = out / "data" / "sim-like-n12-s0"
    seen = {"made before training": [], "read as": []}
    real_parallel, real_task_sets = tj.run_parallel, tj.task_sets

    def parallel(*a, **k):  # every simulated set made once, before any worker could race for it
        seen["made before training"].append(sim_cache.exists())
        return real_parallel(*a, **k)

    def task_sets(sset, *a, **k):
        seen["read as"].append(type(sset).__name__)
        return real_task_sets(sset, *a, **k)

    monkeypatch.setattr(tj, "run_parallel", parallel)
    monkeypatch.setattr(tj, "task_sets", task_sets)
    doc = tj.transfer(_cfg(site), out, progress=False)
    assert seen["made before training"] and all(seen["made before training"])
    # the simulated set read a part at a time (a worker never holds 10 000 scenarios whole)
    assert "ScenarioFolder" in seen["read as"]
    assert set(doc["results"]) == {"arnp:real", "arnp:sim12", "arnp:sim12+ft", "cv", "blr"}
    for k in ("arnp:real", "arnp:sim12+ft"):
        assert {"all", "keep"} <= set(doc["results"][k])
    assert set(doc["paired"]["arnp:sim12+ft"]) == {"blr", "cv", "arnp:real"}
    assert "arnp:real" not in doc["paired"]["arnp:real"]
    run = json.loads((out / "runs" / "s0" / "arnp" / "sim12+ft" / "config.json").read_text())
    assert run["init_from"].endswith("sim12")
    sim = json.loads((out / "sim_fit.json").read_text())
    assert sim["config"]["lane_width"] == pytest.approx(3.4)  # the fitted simulator
    md = (out / "transfer.md").read_text()
    assert "## crossing" in md or "## keep" in md
    # a rerun reuses every run and the fit: nothing is trained or searched again
    calls = []
    from arnp_pyro.experiments import common

    monkeypatch.setattr(common, "fit", lambda *a, **k: calls.append("fit"))  # every training
    monkeypatch.setattr(tj, "fit_simulator", lambda *a, **k: calls.append("sim"))
    again = tj.transfer(_cfg(site), out, progress=False)
    assert calls == []
    assert again["results"] == doc["results"]


def test_the_curve_trains_nested_real_subsets_and_pairs_each_with_its_own_size(site, tmp_path):
    """``real_sizes``: each size trains the real-only run, the fine-tuning and BLR on the first
    N of one nested order of the training split; validation and test stay whole; every result
    of a size is paired with the real-only run and BLR of that size."""
    out = tmp_path / "t"
    cfg = _cfg(site, real_sizes=(5, 9), floors=("blr",), finetune_steps=2, steps=2)
    doc = tj.transfer(cfg, out, progress=False)
    ids = {w: [set(t.scenarios["scenario_id"]) for t in tj._tasks(cfg, out, w)]
           for w in ("real", "real@5", "real@9")}  # fmt: skip
    assert [len(s) for s in ids["real@5"][:1] + ids["real@9"][:1]] == [5, 9]
    assert ids["real@5"][0] < ids["real@9"][0] < ids["real"][0]  # nested, in the training split
    assert ids["real@5"][1:] == ids["real"][1:]  # validation and test untouched
    assert {"arnp:real@5", "arnp:sim12+ft@9", "blr@5", "blr@9"} <= set(doc["results"])
    assert set(doc["paired"]["arnp:sim12+ft@5"]) == {"blr@5", "arnp:real@5"}
    assert tj.paired_refs("blr@5") == ["blr@5", "cv", None, None]
    assert tj.paired_refs("arnp:real@5") == ["blr@5", "cv", "arnp:real@5", None]
    # a variant of another model is paired with that model's same variant too
    assert tj.paired_refs("arnp-blr:sim12+ft") == ["blr", "cv", "arnp-blr:real", "arnp:sim12+ft"]
    run = json.loads((out / "runs" / "s0" / "arnp" / "sim12+ft@9" / "config.json").read_text())
    assert run["init_from"].endswith("sim12")  # the pretraining shared with the whole split
    cols, rows = tj.curve_table(doc)
    assert [r[1] for r in rows] == [5, 9, len(ids["real"][0])]
    assert "the curve" in (out / "transfer.md").read_text()
    with pytest.raises(ValueError, match="real_sizes: 99 is more than"):
        tj.transfer(_cfg(site, real_sizes=(99,)), out, progress=False)


def test_transfer_refuses_bad_settings_before_work(site, tmp_path, capsys):
    with pytest.raises(ValueError, match="data"):
        TransferConfig()
    with pytest.raises(ValueError, match="pretrain_sizes"):
        _cfg(site, pretrain_sizes=(2,))
    assert main(["transfer", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "the transfer job needs a real site" in capsys.readouterr().err
    # sizes parse as numbers (an empty default gives no type to read off)
    with pytest.raises(SystemExit):  # argparse's own refusal
        main(["transfer", "--data", str(site), "--out", str(tmp_path / "x"), "--quiet",
              "--real-sizes", "2"])  # fmt: skip
    assert "--real-sizes: 2 is out of range" in capsys.readouterr().err
    assert not (tmp_path / "x" / "transfer.json").exists()


def test_the_fine_tuning_starts_from_the_pretrained_weights(site, tmp_path):
    """With no step to take, a fine-tuned run is its pretrained run (the weights are loaded,
    not drawn anew); a run trained from scratch is not."""
    from arnp_pyro.inference.checkpoint import load_run

    out = tmp_path / "t"
    tj.transfer(_cfg(site, finetune_steps=1, finetune_lr=1e-12), out, progress=False)
    runs = out / "runs" / "s0" / "arnp"
    p0 = load_run(runs / "sim12")[0].state_dict()
    p1 = load_run(runs / "sim12+ft")[0].state_dict()
    pr = load_run(runs / "real")[0].state_dict()
    keys = [k for k in p0 if p0[k].is_floating_point() and p0[k].numel() > 1]
    assert all(np.allclose(p0[k], p1[k], atol=1e-6) for k in keys)
    assert not all(np.allclose(p0[k], pr[k], atol=1e-6) for k in keys)


def test_unknown_neighbours_are_told_apart_from_an_empty_road():
    """``unobserved_neighbours="unknown"``: the slots of a scenario whose source saw no
    neighbours carry presence -1; a scenario with observed neighbours is as before."""
    from arnp_pyro.data import TaskConfig, TaskSet

    s = simulate(n_scenarios=4, seed=2)
    seen = s.scenarios.assign(neighbours_observed=[True, True, False, False])
    marked = type(s)(s.tracks, seen, {})
    a = TaskSet(marked, TaskConfig())
    b = TaskSet(marked, TaskConfig(unobserved_neighbours="unknown"))
    pairs = a.eval_pairs
    xa, xb = a.batch(pairs).xc, b.batch(pairs).xc
    blind = torch.tensor([not seen["neighbours_observed"].iloc[m] for m, _ in pairs])
    pres = [5 * k + 4 for k in range(8)]  # the eight slots' presence flags
    assert torch.equal(xa[~blind], xb[~blind])
    assert (xb[blind][..., pres] == -1).all()
    assert (xa[blind][..., pres] >= 0).all()
    with pytest.raises(ValueError, match="unobserved_neighbours"):
        TaskConfig(unobserved_neighbours="maybe")


def test_the_pooled_variant_trains_on_every_site_and_scores_this_one(site, tmp_path):
    other = tmp_path / "other"
    simulate(n_scenarios=20, seed=8).ego_only().with_split(seed=0).save(other)
    out = tmp_path / "t"
    doc = tj.transfer(_cfg(site, pool_with=(str(other),), pretrain_sizes=(12,)), out,
                      progress=False)  # fmt: skip
    assert "arnp:pooled" in doc["results"]
    run = json.loads((out / "runs" / "s0" / "arnp" / "pooled" / "config.json").read_text())
    assert run["task_config"]["unobserved_neighbours"] == "unknown"
    assert run["n_train"] > json.loads((out / "runs" / "s0" / "arnp" / "real" /
                                        "config.json").read_text())["n_train"]  # fmt: skip
    assert (
        doc["results"]["arnp:pooled"]["all"]["n_forecasts"]
        == (doc["results"]["arnp:real"]["all"]["n_forecasts"])
    )  # the same test tasks
    with pytest.raises(ValueError, match="pool_with"):
        _cfg(site, pool_with=(str(tmp_path / "nowhere"),))


def test_an_output_folder_holds_one_site(site, tmp_path):
    out = tmp_path / "t"
    tj._claim(out, _cfg(site))
    tj._claim(out, _cfg(site))  # the same site again: fine
    with pytest.raises(ValueError, match="holds the transfer of"):
        tj._claim(out, _cfg(site, seed=3))
