"""The candidate-fix comparison (``experiments/calibration_candidates.py``), end to end on a
tiny simulated set: each candidate trains with its own change, results are saved as they are
made and a rerun trains nothing, and the seed ensemble is the mixture of the eq5 runs."""

from __future__ import annotations

import json

import pytest
import torch
from study_scripts import load

from arnp_pyro.inference.checkpoint import read_run_config

cc = load("calibration_candidates")


def test_candidates_end_to_end_and_resumable(tmp_path, monkeypatch, capsys):
    torch.set_num_threads(1)
    names = "eq5,ml,ensemble,ensemble_ml"
    argv = ["--n-scenarios", "30", "--out", str(tmp_path), "--candidates", names,
            "--seeds", "0,1", "--steps", "10", "--samples", "2"]  # fmt: skip
    assert cc.main(argv) == 0
    names = sorted(p.stem for p in (tmp_path / "results").glob("*.json"))
    assert names == ["blr-s0", "cv-s0", "ensemble", "ensemble_ml", "eq5-s0", "eq5-s1", "ml-s0",
                     "ml-s1"]  # fmt: skip
    fit = read_run_config(tmp_path / "runs" / "ml-s1")["fit_config"]
    assert fit["objective"] == "ml" and fit["num_particles"] == 8
    assert read_run_config(tmp_path / "runs" / "eq5-s0")["fit_config"]["objective"] == "trace"
    # the ensemble: both eq5 runs' draws side by side
    a = cc._load_forecasts(tmp_path / "runs" / "eq5-s0" / "test_forecasts.pt")
    b = cc._load_forecasts(tmp_path / "runs" / "eq5-s1" / "test_forecasts.pt")
    assert a.samples.shape[0] == 2 and not torch.equal(a.loc, b.loc)
    for name in ("eq5-s0", "eq5-s1", "ml-s0", "ml-s1"):  # each run's own forecasts are kept
        kept = cc._summary(cc._load_forecasts(tmp_path / "runs" / name / "test_forecasts.pt"))
        res = json.loads((tmp_path / "results" / f"{name}.json").read_text())
        assert kept["all"]["nll"] == pytest.approx(res["all"]["nll"], rel=1e-6)
    ens = json.loads((tmp_path / "results" / "ensemble.json").read_text())
    one = json.loads((tmp_path / "results" / "eq5-s0.json").read_text())
    assert ens["seed"] == [0, 1] and ens["all"]["n"] == one["all"]["n"] == a.y.shape[0]
    assert ens["all"]["nll"] != one["all"]["nll"]
    table = (tmp_path / "candidates.md").read_text()
    for row in ("| blr | 1 |", "| eq5 | 2 |", "| ml | 2 |", "| ensemble | 1 |"):
        assert row in table
    # a rerun reads every result and trains nothing
    monkeypatch.setattr(cc, "train_or_reuse", lambda *a, **k: pytest.fail("trained again"))
    assert cc.main(argv) == 0
    with pytest.raises(SystemExit):
        cc.main([*argv[:4], "--candidates", "nosuch"])
    assert "unknown ['nosuch']" in capsys.readouterr().err
