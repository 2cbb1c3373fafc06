"""The simulator fitted to a real set (``arnp simulate --like``): its statistics, that it reads
the training split alone, that it recovers known settings, and the command."""

import json

import numpy as np
import pandas as pd
import pytest

from arnp_pyro.cli import main
from arnp_pyro.data import ScenarioSet
from arnp_pyro.data.simulator import SimConfig, simulate
from arnp_pyro.data.simulator.fit import _read_off, fit_simulator, like_statistics

# the "real" set: simulated with settings the fit has to find (the default's are 3.66 m, the
# i80 regime's lanes and speeds, a headway factor of 1 and weaving of 0.02 m/s)
TRUE = dict(lane_width=3.3, lane_speed=(13.0, 16.0), n_lanes=3, keep_fraction=0.5,
            left_fraction=0.3, headway_scale=1.8, weave_sd_median=0.08, regime="us101")  # fmt: skip


@pytest.fixture(scope="module")
def real():
    return simulate(n_scenarios=60, seed=11, **TRUE).with_split(seed=0)


def _two_car_set(gap: float, lane_other: int) -> ScenarioSet:
    """An ego and one car ahead of it, ``gap`` m bumper to bumper, on lane ``lane_other``."""
    t = np.round(np.arange(-20, 21) * 0.1, 6)
    rows = []
    for agent, (y0, lane) in enumerate([(0.0, 2), (gap + 4.5, lane_other)]):
        rows.append(pd.DataFrame({
            "scenario_id": "s", "agent_id": agent, "is_ego": agent == 0,
            "frame": np.arange(len(t)), "t": t, "x": 5.5, "y": y0 + 10 * (t + 2),
            "vx": 0.0, "vy": 10.0, "ax": 0.0, "ay": 0.0, "length": 4.5, "width": 1.8,
            "lane_id": lane, "fixed_role": "",
        }))  # fmt: skip
    sc = pd.DataFrame([{"scenario_id": "s", "kind": "keep", "source": "test", "site": "t",
                        "split": "train", "origin_lane": 2, "target_lane": 2, "lane_x0": 0.0,
                        "lane_width": 3.66, "n_lanes": 3}])  # fmt: skip
    return ScenarioSet(pd.concat(rows, ignore_index=True), sc, {})


def test_the_front_gap_and_density_are_measured_bumper_to_bumper_in_the_ego_lane():
    got = like_statistics(_two_car_set(gap=20.0, lane_other=2))
    assert np.allclose(got["front_gap"], 20.0)  # every whole second of -2..2 s
    assert len(got["front_gap"]) == 5
    assert np.all(got["neighbour_density"] == 1)
    beside = like_statistics(_two_car_set(gap=20.0, lane_other=3))
    assert "front_gap" not in beside  # a car on the next lane is no leader
    far = like_statistics(_two_car_set(gap=60.0, lane_other=2))
    assert np.all(far["neighbour_density"] == 0)  # 64.5 m ahead: outside the 50 m


def test_the_read_off_settings_are_those_of_the_training_split(real):
    got = _read_off(real.split("train"))
    assert got["lane_width"] == pytest.approx(3.3)
    assert got["n_lanes"] == 3
    assert got["regime"] == "us101"
    kinds = real.split("train").kind_counts()
    assert got["keep_fraction"] == pytest.approx(kinds["keep"] / sum(kinds.values()))
    lo, hi = got["lane_speed"]
    assert 10.0 < lo < hi < 19.0


def _with_other_splits_changed(sset: ScenarioSet) -> ScenarioSet:
    """``sset`` with the tracks of its validation and test scenarios changed (faster, wider)."""
    tr = sset.tracks.copy()
    held = sset.scenarios.loc[sset.scenarios["split"] != "train", "scenario_id"]
    m = tr["scenario_id"].isin(held)
    tr.loc[m, "vy"] *= 2.0
    tr.loc[m, "x"] *= 1.3
    tr.loc[m, "y"] *= 1.5
    sc = sset.scenarios.copy()
    sc.loc[sc["split"] != "train", "lane_width"] = 4.5
    return ScenarioSet(tr, sc, dict(sset.meta))


def _fit(sset):
    return fit_simulator(sset, n_trials=1, n_scenarios=10, seed=0).to_dict()


def test_the_fit_reads_the_training_split_alone(real, monkeypatch):
    """Counterfactual: what the validation and test scenarios hold does not move the fit. The
    mutant, a fit that reads every split, is caught by the same comparison."""
    changed = _with_other_splits_changed(real)
    assert _fit(changed) == _fit(real)
    monkeypatch.setattr(ScenarioSet, "split", lambda self, name: self)
    assert _fit(changed) != _fit(real)


def test_the_fit_moves_the_simulator_towards_the_real_set(real):
    fit = fit_simulator(real, n_trials=3, n_scenarios=30, seed=0)
    assert fit.config.lane_width == pytest.approx(3.3)
    assert fit.config.regime == "us101"
    mean = {k: np.mean(list(getattr(fit, k).values())) for k in ("ks_before", "ks_after")}
    assert mean["ks_after"] < mean["ks_before"] - 0.1
    assert fit.ks_after["longitudinal_speed"] < fit.ks_before["longitudinal_speed"]
    assert fit.ks_after["keep_lateral_speed"] < fit.ks_before["keep_lateral_speed"]
    assert fit.searched["weave_sd_median"] > 0.03  # towards the true 0.08, from 0.02
    assert "| mean |" in fit.table()


def test_the_fit_needs_a_training_split(real):
    sc = real.scenarios.copy()
    sc["split"] = "test"
    with pytest.raises(Exception, match="no scenario has split 'train'"):
        fit_simulator(ScenarioSet(real.tracks, sc, {}), n_trials=1, n_scenarios=10)


def test_simulate_like_writes_the_fitted_set_and_its_report(real, tmp_path, capsys):
    src = real.save(tmp_path / "real")
    out = tmp_path / "sim"
    rc = main(["simulate", "--like", str(src), "--like-trials", "1", "--like-scenarios", "10",
               "--n-scenarios", "6", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0
    got = ScenarioSet.load(out)
    assert len(got) == 6
    assert np.allclose(got.scenarios["lane_width"], 3.3)
    report = json.loads((out / "sim_fit.json").read_text())
    assert report["config"]["lane_width"] == pytest.approx(3.3)
    assert set(report["ks_after"]) == set(report["ks_before"])
    assert "K-S fitted" in capsys.readouterr().out
    cfg = SimConfig(**{**report["config"], "n_scenarios": 2})  # the saved config reads back
    assert cfg.lane_speed == tuple(report["config"]["lane_speed"])


def test_simulate_like_refuses_a_regime_and_a_missing_path(real, tmp_path, capsys):
    src = real.save(tmp_path / "real")
    assert main(["simulate", "--like", str(src), "--regime", "i80", "--quiet"]) == 2
    assert "--regime: the fit to --like chooses the regime" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--like", str(tmp_path / "nowhere")])
    assert "nowhere: no such file or folder" in capsys.readouterr().err
