"""Coverage conditional on what is known at t0 (Mondrian split-conformal): each group reaches
its level where the marginal recalibration does not; the groups never read the future."""

from dataclasses import replace

import numpy as np
import pyro
import pytest
import torch

import arnp_pyro
from arnp_pyro.data import ScenarioSet, TaskSet, load_any, simulate
from arnp_pyro.data.schema import causal_diff
from arnp_pyro.inference import FitConfig, fit
from arnp_pyro.inference.conditional import MondrianConformal, group_coverage, t0_features
from arnp_pyro.inference.evaluate import Forecasts, spread_scaled
from arnp_pyro.inference.recalibration import fit_coverage_scaling
from arnp_pyro.models import build


def _synthetic(n: int, seed: int):
    """Forecasts N(0, 1.5) of outcomes whose spread depends on a feature known at t0: speed
    under 0.5 m/s gives outcomes N(0, 0.7), above it N(0, 3)."""
    g = np.random.default_rng(seed)
    speed = g.uniform(0, 1, n)
    sd = np.where(speed < 0.5, 0.7, 3.0)
    y = torch.as_tensor(g.normal(size=(n, 1, 2)) * sd[:, None, None], dtype=torch.float)
    loc = torch.zeros(1, n, 1, 2)
    f = Forecasts(loc, torch.full((1, n, 1, 2), 1.5), loc.clone(), y,
                  torch.ones(n, 1, dtype=torch.bool), torch.full((n, 1), 3.0),
                  [f"s{seed}-{i}" for i in range(n)], None, ["keep"] * n, ["keep"] * n)  # fmt: skip
    return f, {"lateral_speed": speed, "p_change": g.uniform(0, 1, n)}


def test_each_group_reaches_its_level_where_the_marginal_factor_does_not():
    fv, xv = _synthetic(3000, 0)
    ft, xt = _synthetic(6000, 1)
    cal = MondrianConformal.fit(fv, xv, 0.9, by=("lateral_speed",), n_bins=2)
    groups = cal.groups(xt)
    got = group_coverage(cal.apply(ft, xt), groups)
    assert set(got) == {"lateral_speed:0", "lateral_speed:1"}
    for g in got.values():
        assert g["coverage"] == pytest.approx(0.9, abs=0.02)
    marginal = spread_scaled(ft, fit_coverage_scaling(fv.loc, fv.scale, fv.y, fv.mask, 0.9))
    m = group_coverage(marginal, groups)
    assert m["lateral_speed:0"]["coverage"] > 0.97  # too wide where the outcomes are calm
    assert m["lateral_speed:1"]["coverage"] < 0.85  # too narrow where they are not
    # a feature that does not tell the groups apart gives the marginal answer
    blind = MondrianConformal.fit(fv, xv, 0.9, by=("p_change",), n_bins=2)
    b = group_coverage(blind.apply(ft, xt), groups)
    assert b["lateral_speed:1"]["coverage"] < 0.85


def test_a_small_group_takes_the_pooled_factor_and_bad_settings_are_refused():
    fv, xv = _synthetic(300, 0)
    cal = MondrianConformal.fit(fv, xv, 0.9, by=("lateral_speed",), n_bins=5, min_group=100)
    assert cal.factors == {}  # 60 a bin: every group falls back
    assert torch.equal(cal.factors_of(xv)[0], cal.pooled)
    with pytest.raises(ValueError, match="lane_offset"):
        MondrianConformal.fit(fv, xv, 0.9, by=("lane_offset",))
    assert cal.describe()["validation_forecasts"]


@pytest.fixture(scope="module")
def changes():
    return simulate(n_scenarios=12, seed=4)


def _future_changed(sset: ScenarioSet, t_cut: float) -> ScenarioSet:
    """The ego's track after ``t_cut`` pushed 2 m sideways over 3 s (velocities recomputed
    causally), every change's side flipped."""
    tr = sset.tracks.copy()
    e = tr["is_ego"].to_numpy()
    after = e & (tr["t"].to_numpy() > t_cut + 1e-9)
    tr.loc[after, "x"] += np.minimum(tr.loc[after, "t"] - t_cut, 3.0) * (2.0 / 3.0)
    for _, idx in tr[e].groupby("scenario_id").groups.items():
        tr.loc[idx, "vx"] = causal_diff(tr.loc[idx, "x"].to_numpy())
    sc = sset.scenarios.copy()
    sc["kind"] = sc["kind"].map({"left": "right", "right": "left", "keep": "keep"})
    sc["target_lane"] = -1  # the annotation no longer names the lane either
    return ScenarioSet(tr, sc)


class _FutureState(TaskSet):
    """A mutant: the 'state at t0' taken from the last target frame (after t0)."""

    def batch(self, pairs, with_targets=True, **kw):
        b = super().batch(pairs, True, **kw)
        later = b.ego_state_t0.clone()
        later[:, 0] = later[:, 0] + b.yt[:, -1, 0]
        later[:, 2] = b.yt[:, -1, 0] / b.lead[:, -1]
        return replace(b, ego_state_t0=later)


@pytest.mark.parametrize("cls", [TaskSet, _FutureState])
def test_the_groups_do_not_move_when_the_future_or_the_label_changes(changes, cls):
    t_cut = -1.0
    a, b = cls(changes), cls(_future_changed(changes, t_cut))
    assert a.eval_pairs == b.eval_pairs
    keep = [i for i, (m, k) in enumerate(a.eval_pairs) if float(a.tensors.t[m, k]) <= t_cut]
    pairs = [a.eval_pairs[i] for i in keep]
    assert not torch.equal(TaskSet.batch(a, pairs).yt, TaskSet.batch(b, pairs).yt)  # moved
    fa, fb = t0_features(a), t0_features(b)
    same = all(np.array_equal(fa[k][keep], fb[k][keep], equal_nan=True) for k in fa)
    assert same == (cls is TaskSet)


def test_the_lane_offset_is_from_the_lane_centre(changes):
    tasks = TaskSet(changes)
    feats = t0_features(tasks)
    b = tasks.batch(tasks.eval_pairs[:5], with_targets=False)
    w = float(changes.scenarios["lane_width"].iloc[0])
    x = b.ego_state_t0[:, 0].double().numpy()
    expect = np.abs(x - (np.floor(x / w) + 0.5) * w)  # lane_x0 = 0 in the simulator
    assert np.allclose(feats["lane_offset"][:5], expect)
    assert (feats["lane_offset"] <= w / 2 + 1e-9).all()
    assert "p_change" not in feats


def test_predict_takes_the_mondrian_calibration(tmp_path):
    torch.set_num_threads(1)
    simulate(n_scenarios=40, seed=3).save(tmp_path / "sim")
    sset = load_any(tmp_path / "sim")
    small = {"rnn_hidden": 8, "hidden": [16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}
    m = build("arnp", small, seed=0)
    cfg = FitConfig(steps=10, batch_size=8, val_every=10, checkpoint_every=10, log_every=10,
                    val_tasks=8, val_samples=2, seed=0, num_threads=1)  # fmt: skip
    info = {"data": str(tmp_path / "sim")}
    fit(m, TaskSet(sset.split("train")), TaskSet(sset.split("val")), cfg,
        run_dir=tmp_path / "run", progress=False, run_info=info)  # fmt: skip
    pyro.clear_param_store()
    forecast = arnp_pyro.load_run(tmp_path / "run")
    raw = forecast.predict(num_samples=8, seed=0)
    dt = forecast.predict(calibration="mondrian", num_samples=8, seed=0)
    assert dt.attrs["calibration"] == "mondrian"
    lat = dt.posterior_predictive["lateral"].sel(lead=3.0)
    lat0 = raw.posterior_predictive["lateral"].sel(lead=3.0)
    assert not np.allclose(lat.std(("chain", "draw")), lat0.std(("chain", "draw")))


def test_a_horizon_short_of_3_s_groups_by_the_lateral_speed_alone():
    fv, xv = _synthetic(400, 0)
    short = replace(fv, lead=torch.full_like(fv.lead, 2.0))
    feats = {"lateral_speed": xv["lateral_speed"]}  # what t0_features gives without 3 s
    cal = MondrianConformal.fit(short, feats, 0.9)
    assert cal.by == ("lateral_speed",)
