"""The sim-to-real diagnosis script runs end to end on a small setting and reports every
phase it measures; "real" data here is a second simulated set saved to a folder."""

import json

import numpy as np
import pytest
from study_scripts import load

from arnp_pyro.data import simulate


def test_sim2real_zero_shot_script(tmp_path):
    mod = load("sim2real_zero_shot")
    real = simulate(n_scenarios=12, seed=5).ego_only()
    # one of the two changes of the test split is flattened to a tenth of a lane
    test_ids = list(real.with_split(seed=0).split("test").scenarios["scenario_id"])
    assert len(test_ids) == 2
    tr, m = real.tracks, real.tracks["scenario_id"] == test_ids[0]
    tr.loc[m, "x"] = tr.loc[m, "x"].iloc[0] + 0.1 * (tr.loc[m, "x"] - tr.loc[m, "x"].iloc[0])
    real.save(tmp_path / "real")
    args = ["--data", str(tmp_path / "real"), "--out", str(tmp_path / "out"), "--n-scenarios", "14",
            "--steps", "20", "--eval-scenarios", "3", "--threads", "1"]  # fmt: skip
    assert mod.main(args) == 0
    (res,) = [json.loads(p.read_text()) for p in (tmp_path / "out").glob("result-*.json")]
    for split in ("sim_train", "sim_test", "real_test"):  # the real split by default
        a = res[split]["all"]
        assert a["n"] > 0 and np.isfinite(a["lateral_rmse"])
        assert 0 <= a["coverage_90"] <= 1 and 0 <= a["coverage_90_variance_scaled"] <= 1
        lo, hi = a["coverage_90_ci95"]
        assert lo <= a["coverage_90"] <= hi
        assert 0 <= a["coverage_50_lateral"] <= a["coverage_90"] and a["qce_lateral"] >= 0
        assert a["sharpness_90_lateral"] > 0 and a["crps_lateral"] > 0
    # the spread scaling fitted on the simulated validation crossings widens (or narrows) every
    # 90 % interval at 3 s by its lateral factor there, exactly
    c_lat = res["crossing_scaling_3s"][0]
    assert 0.25 <= c_lat <= 4.0
    for split in ("sim_test", "real_test"):
        cs = res[split]["crossing_scaled"]["all"]
        raw = res[split]["all"]["sharpness_90_lateral"]
        assert cs["sharpness_90_lateral"] == pytest.approx(c_lat * raw, rel=1e-4)
        assert 0 <= cs["coverage_90"] <= 1 and np.isfinite(cs["nll_lateral"])
        lo, hi = cs["coverage_90_ci95"]
        assert lo <= cs["coverage_90"] <= hi
    # the diagnostic slice leaves the flattened change out; simulated changes all move one
    # lane, so the simulated splits have no slice
    sl = res["real_test"]["one_lane_changes_and_keeps"]
    assert sl["n_scenarios"] == 1 and 0 < sl["n"] < res["real_test"]["all"]["n"]
    assert "one_lane_changes_and_keeps" not in res["sim_test"]
    assert mod.main(args) == 0  # a rerun reuses the simulated set and the run
    assert len(list((tmp_path / "out").glob("run-*"))) == 1
    # another fit setting trains its own run, with that setting
    assert mod.main(args + ["--fit-config", '{"objective": "meanfield"}']) == 0
    (mf,) = [p for p in (tmp_path / "out").glob("run-*") if "-fit" in p.name]
    assert json.loads((mf / "config.json").read_text())["fit_config"]["objective"] == "meanfield"
    # another model seed: its own run, trained from that seed, on the same data and splits
    assert mod.main(args + ["--model-seed", "3"]) == 0
    (m3,) = (tmp_path / "out").glob("run-*-ms3")
    assert json.loads((m3 / "config.json").read_text())["fit_config"]["seed"] == 3
    assert len(list((tmp_path / "out").glob("sim-*"))) == 1
    # the ensemble of seeds 0 (the untagged run) and 3: scored, nothing trained
    runs = sorted(p.name for p in (tmp_path / "out").glob("run-*"))
    assert mod.main(args + ["--ensemble-seeds", "0,3"]) == 0
    assert sorted(p.name for p in (tmp_path / "out").glob("run-*")) == runs
    (ens,) = [json.loads(p.read_text()) for p in (tmp_path / "out").glob("result-ensemble-*")]
    assert (
        ens["model_seed"] == [0, 3] and ens["real_test"]["all"]["n"] == res["real_test"]["all"]["n"]
    )
    one = json.loads(next((tmp_path / "out").glob("result-run-*-ms3-*.json")).read_text())
    assert ens["real_test"]["nll_per_point"] not in (
        res["real_test"]["nll_per_point"],
        one["real_test"]["nll_per_point"],
    )
    with pytest.raises(SystemExit, match="--model-seed 4"):
        mod.main(args + ["--ensemble-seeds", "0,4"])
    # a run that was stopped before its end (its best.pt kept) is not scored as it is: an
    # ensemble refuses it, and a rerun trains it on from its checkpoint to the end
    cfg_path = m3 / "config.json"
    saved = json.loads(cfg_path.read_text())
    cfg_path.write_text(json.dumps({**saved, "completed": False}))
    assert (m3 / "best.pt").exists()
    with pytest.raises(SystemExit, match="--model-seed 3"):
        mod.main(args + ["--ensemble-seeds", "0,3"])
    assert mod.main(args + ["--model-seed", "3"]) == 0
    assert json.loads(cfg_path.read_text())["completed"] is True


def real_crossing_forecasts(res, real_folder):
    """The real train + val forecasts of the crossing phase that the script scores."""
    from arnp_pyro.data import load_any
    from arnp_pyro.data.stats import cv_deviation_samples

    real = load_any(str(real_folder)).with_split(seed=res["split_seed"])
    test = set(real.split("test").scenarios["scenario_id"])
    fit = real.subset([s for s in real.scenarios["scenario_id"] if s not in test])
    return cv_deviation_samples(fit)["crossing"]


def test_sim_calibration_script(tmp_path, real_folder):
    """The settings comparison runs on two small simulated sets and reads the real sequences:
    the end-offset spread that matches the real total shifts (``tests/test_simulator.py``)
    shows here as the smaller shift K-S, and nothing is unexplained beyond the whole spread."""
    mod = load("sim_calibration")
    base = {"p_abort": 0.0, "vehicles_per_lane": 3}
    wide = {**base, "final_offset_sd": 0.8}
    args = ["--data", str(real_folder), "--out", str(tmp_path), "--n", "40"]
    assert mod.main(args + [json.dumps(base), json.dumps(wide)]) == 0
    res = json.loads((tmp_path / "calibration.json").read_text())
    a, b = (res["settings"][json.dumps(s, sort_keys=True)] for s in (base, wide))
    assert b["ks_marginals"]["lateral_shift"] < a["ks_marginals"]["lateral_shift"]
    for r in (a, b, res["real"]):
        assert r["unexplained_sd"]["changes"] <= 1.05 * r["deviation_sd"]["changes"]
        assert r["unexplained_sd"]["changes"] > 0.1
    assert set(a["ks_deviation"]) == {"before", "crossing", "after"}
    # the simulator's history-to-future link, scored on the real sequences: the real forecasts
    # of the crossing phase are all scored, and no fit is perfect on either side
    t = a["transfer"]["crossing"]
    assert t["n_real"] == len(real_crossing_forecasts(res, real_folder))
    assert 0.05 < t["sim_rmse"] and 0.05 < t["real_rmse"] < 5.0
    assert len(list(tmp_path.glob("sim-n40-*"))) == 2  # cached for a rerun
    # through the real files' reader (t = 0 at the half-shift instant, real extents), the
    # spread of how far a change goes on in 3 s shrinks: half of the shift is left by definition
    assert mod.main(args + ["--reader", json.dumps(wide)]) == 0
    read = json.loads((tmp_path / "calibration.json").read_text())
    assert read["reader"] and len(list(tmp_path.glob("sim-n40-*"))) == 2
    seen = read["settings"][json.dumps(wide, sort_keys=True)]
    w0, w1 = b["after_crossing"], seen["after_crossing"]
    assert w1["shift_p90"] - w1["shift_p10"] < 0.8 * (w0["shift_p90"] - w0["shift_p10"]), (w0, w1)
    assert seen["ks_marginals"] == b["ks_marginals"]


def test_phase_spread_reads_the_mixture_of_the_samples_at_3_s():
    """Two samples with lateral means -1 and +1 and s.d. 1 at every target: the predictive at
    3 s has mean 0 and s.d. sqrt(2) (mean variance plus variance of the means); a forecast
    whose 3 s target is padding is left out."""
    import torch

    from arnp_pyro.inference.evaluate import Forecasts

    mod = load("phase_spread")
    B, Nt = 3, 40
    loc = torch.zeros(2, B, Nt, 2)
    loc[0, ..., 0], loc[1, ..., 0] = -1.0, 1.0
    lead = (torch.arange(1, Nt + 1) * 0.1).expand(B, Nt)
    mask = torch.ones(B, Nt, dtype=torch.bool)
    mask[2, 29] = False  # the 3 s target of the third forecast
    y = torch.arange(B, dtype=torch.float)[:, None, None].expand(B, Nt, 2).clone()
    f = Forecasts(loc, torch.ones_like(loc), loc, y, mask, lead, ["a", "b", "c"],
                  phase=["crossing", "keep", "after"])  # fmt: skip
    m, sd, truth, ph = mod.at_lead(f)
    np.testing.assert_allclose(m, 0.0, atol=1e-6)
    np.testing.assert_allclose(sd, np.sqrt(2.0), rtol=1e-6)
    np.testing.assert_allclose(truth, [0.0, 1.0])
    assert list(ph) == ["crossing", "keep"]


def test_a_shared_normaliser_is_the_one_fit_computes(small_sim, tmp_path):
    """A job fits each protocol's normaliser once for all its models: the model trained with
    it is the model trained without it (fit computing its own)."""
    import torch

    from arnp_pyro.data import Normalizer
    from arnp_pyro.experiments.common import JobSettings, job_fit_config, task_sets, train_or_reuse

    sset = small_sim.with_split(seed=0)
    tr, va = task_sets(sset, JobSettings(history_s=3.0), "causal", ("train", "val"))
    fcfg = job_fit_config(6, 4, 1e-3, seed=2)
    a, _ = train_or_reuse("arnp", tmp_path / "a", tr, va, fcfg, seed=2)
    shared = Normalizer.fit(tr, seed=2)
    b, _ = train_or_reuse("arnp", tmp_path / "b", tr, va, fcfg, seed=2, normalizer=shared)
    assert a.normalizer == b.normalizer == shared
    for (k, p), q in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(p, q), k
