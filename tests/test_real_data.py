"""A small run on the real I-80 lane changes (skipped when ../shared/data is absent)."""

import pytest

from arnp_pyro.experiments.reproduce import ReproduceConfig, reproduce


def _pooled(groups, h):
    """RMSE over several groups' forecasts at horizon ``h`` (from their RMSEs and counts)."""
    n = [g["per_horizon"][h]["n"] for g in groups]
    sq = [g["per_horizon"][h]["lateral_rmse"] ** 2 * k for g, k in zip(groups, n, strict=True)]
    return (sum(sq) / sum(n)) ** 0.5


def test_reproduce_on_real_kinematics_with_sim_to_real(real_folder, tmp_path):
    cfg = ReproduceConfig(
        quick=True,
        data=str(real_folder),
        steps=10,
        models=("arnp", "cv"),
        protocols=("causal", "paper"),
        data_efficiency=(10,),
        data_efficiency_models=("cv",),
        data_efficiency_steps=5,
        few_shot_points=(0, 10),
        few_shot_models=("cv",),
        num_samples=4,
        sim2real=True,
        sim2real_n_scenarios=16,
        sim2real_finetune_steps=5,
    )
    m = reproduce(cfg, tmp_path / "out", progress=False)
    paper = m["protocols"]["paper"]
    assert "surrounding vehicles" in paper["skipped"] and not paper["models"]
    causal = m["protocols"]["causal"]["models"]
    assert set(causal) == {"arnp", "cv"}
    assert sum(m["data"]["scenarios"].values()) == 205
    assert m["data"]["kinds"] == {"left": 124, "right": 41, "keep": 40}
    # the constant-velocity floor on the real lane changes (README of the data: 0.13 m at 1 s,
    # 0.46 m at 2 s on its own forecast grid, over the changes' forecasts)
    ph = causal["cv"]["per_phase"]
    assert "keep" in ph and ph["keep"]["per_horizon"]["2"]["lateral_rmse"] < 0.46
    cv = {
        h: {"lateral_rmse": _pooled([ph[g] for g in ("before", "crossing", "after")], h)}
        for h in ("1", "2")
    }
    assert cv["1"]["lateral_rmse"] == pytest.approx(0.13, abs=0.05)
    assert cv["2"]["lateral_rmse"] == pytest.approx(0.46, abs=0.12)
    s2r = m["sim_to_real"]
    assert set(s2r["curves"]) >= {"0", "5"}
    assert {"sim+finetune", "real-only", "cv"} <= set(s2r["curves"]["5"])
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Skipped:" in report and "Sim-to-real" in report
    for metric in ("rmse3", "nll"):  # its curves drawn and named in the report
        name = f"sim_to_real_{metric}.png"
        assert name in m["figures"]["curves"] and f"figures/{name}" in report
        assert (tmp_path / "out" / "figures" / name).stat().st_size > 5_000
