"""Sites whose vehicles are seen for 6 to 7 s (as MONA's merge windows): a 2 s history and a
3 s horizon train, evaluate and report end to end; the default 3 s + 4 s task says in one line
why it cannot."""

import json

import numpy as np

from arnp_pyro.cli import main
from arnp_pyro.data import ScenarioSet, simulate

SMALL = {"rnn_hidden": 8, "hidden": [16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}


def _short(tmp_path):
    """Simulated scenarios cut to -3.5 .. +3.0 s around the crossing: 6.5 s of every vehicle."""
    s = simulate(n_scenarios=30, seed=6)
    tr = s.tracks[(s.tracks["t"] >= -3.5 - 1e-9) & (s.tracks["t"] <= 3.0 + 1e-9)]
    short = ScenarioSet(tr.reset_index(drop=True), s.scenarios.copy()).with_split(seed=0)
    return short.save(tmp_path / "short")


def test_a_short_history_and_horizon_work_end_to_end(tmp_path, capsys):
    data = _short(tmp_path)
    run, ev = tmp_path / "run", tmp_path / "ev"
    argv = ["train", "--model", "arnp", "--data", str(data), "--steps", "10", "--out", str(run),
            "--model-config", json.dumps(SMALL), "--quiet"]  # fmt: skip
    assert main([*argv, "--history-s", "2", "--horizon-s", "3"]) == 0
    assert main(["evaluate", "--runs", str(run), "--data", str(data), "--out", str(ev),
                 "--num-samples", "4"]) == 0  # fmt: skip
    m = json.loads((ev / "metrics.json").read_text())
    res = m["protocols"]["causal"]["models"]["arnp"]
    assert "3" in res["per_horizon"] and np.isfinite(res["per_horizon"]["3"]["lateral_rmse"])
    assert "Coverage on the manoeuvre" in (ev / "report.md").read_text()
    capsys.readouterr()
    # the default task (3 s of history, 4 s of horizon) does not fit: one line says why
    assert main([*argv, "--out", str(tmp_path / "run2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "3.0 s of history and 4.0 s of horizon (the longest ego track is 6.5 s)" in err[0]
