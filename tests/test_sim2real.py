"""Sim-to-real reuses a simulator-trained model only for the same simulated data."""

from arnp_pyro.data import simulate
from arnp_pyro.inference.sim2real import sim_to_real


def test_another_n_sim_trains_its_own_model(tmp_path):
    real = simulate(n_scenarios=12, seed=5).ego_only()
    kw = dict(steps=6, sizes=(0,), num_samples=4, eval_t0_step_s=2.0)
    a = sim_to_real(real, tmp_path, n_sim=12, **kw)
    b = sim_to_real(real, tmp_path, n_sim=14, **kw)
    runs = sorted(p.name for p in (tmp_path / "runs" / "sim2real").iterdir())
    assert runs == ["arnp-sim-i80-egoonly-n12-h3-H4", "arnp-sim-i80-egoonly-n14-h3-H4"]
    assert a["n_sim_scenarios"] == 12 and b["n_sim_scenarios"] == 14
    assert a["sim"]["nll_per_point"] != b["sim"]["nll_per_point"]
    again = sim_to_real(real, tmp_path, n_sim=12, **kw)  # reused: the same numbers
    assert again["sim"] == a["sim"]
