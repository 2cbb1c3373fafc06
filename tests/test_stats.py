"""The model-free lateral statistics of :mod:`arnp_pyro.data.stats`, against closed forms."""

import numpy as np
import pandas as pd
import pytest

from arnp_pyro.data.scenario_set import ScenarioSet
from arnp_pyro.data.schema import DT, scenario_row
from arnp_pyro.data.stats import (
    after_crossing_motion,
    cv_deviation_predictability,
    cv_deviation_samples,
    cv_t0_ranges,
    peak_lateral_acceleration,
    samples,
)


def _ego_set(tracks: list[tuple[str, np.ndarray, np.ndarray]]) -> ScenarioSet:
    """An ego-only set of (kind, t, x) tracks."""
    frames, rows = [], []
    for i, (kind, t, x) in enumerate(tracks):
        sid = f"s{i}"
        n = len(t)
        frames.append(
            pd.DataFrame(
                {
                    "scenario_id": sid, "agent_id": 1, "is_ego": True, "frame": np.arange(n),
                    "t": t, "x": x, "y": 8.0 * t, "vx": np.gradient(x, DT), "vy": 8.0,
                    "ax": 0.0, "ay": 0.0, "length": 4.6, "width": 1.85, "lane_id": -1,
                }
            )
        )  # fmt: skip
        rows.append(scenario_row(sid, kind, "test", "test"))
    return ScenarioSet(pd.concat(frames, ignore_index=True), pd.DataFrame(rows), {}, "test")


T = np.round(np.arange(-80, 41) * DT, 6)  # -8 .. +4 s


def test_deviation_of_a_constant_acceleration_is_10_5_a():
    """x = a t^2: the slope of the last 0.5 s is the speed at t0 - 0.25 s, so the position 3 s
    on lies a (9 + 6 * 0.25) = 10.5 a past the extrapolation, at every t0; signed towards the
    change (left is negative x)."""
    a = 0.05
    d = cv_deviation_samples(_ego_set([("right", T, a * T**2), ("left", T, -a * T**2)]))
    assert set(d) == {"before", "crossing", "after"}
    got = np.concatenate(list(d.values()))
    np.testing.assert_allclose(got, 10.5 * a, rtol=1e-9)
    # t0 every 0.5 s from -5 s (3 s of history) to +1 s (3 s of lead left), twice
    assert len(got) == 2 * 13
    assert len(d["before"]) == 2 * 2 and len(d["crossing"]) == 2 * 8  # t0 -5, -4.5 | -4 .. -0.5
    # a keep keeps the recorded sign
    assert cv_deviation_samples(_ego_set([("keep", T, -a * T**2)]))["keep"][0] == pytest.approx(
        -10.5 * a
    )


def test_t0_ranges_select_the_forecast_times():
    s = _ego_set([("right", T, 0.05 * T**2)])
    r = cv_t0_ranges(s)
    assert r == {"before": (-5.0, -4.5), "crossing": (-4.0, -0.5), "after": (0.0, 1.0)}
    d = cv_deviation_samples(s, t0_range={"crossing": (-2.0, -1.0), "after": (9.0, 9.0)})
    assert len(d["crossing"]) == 3 and "after" not in d and len(d["before"]) == 2
    with pytest.raises(ValueError, match="lead_s"):
        cv_deviation_samples(s, lead_s=0.0)


def test_predictability_tells_a_readable_future_from_noise():
    """Curvatures drawn per track: the history's speed change gives the deviation away (R^2
    near 1). A speed that takes an independent step each second (a random walk): what it does
    after t0 is independent of the history, so nothing in it helps (R^2 near 0, residual spread
    the deviation's own)."""
    rng = np.random.default_rng(0)
    readable = [("right", T, a * T**2) for a in rng.uniform(-0.1, 0.1, 60)]
    p = cv_deviation_predictability(_ego_set(readable))
    assert p["changes"]["r2"] > 0.97 and p["changes"]["n"] == 60 * 13
    noisy = []
    for _ in range(60):
        steps = rng.normal(0.0, 0.3, len(T) // 10 + 1)
        v = np.repeat(np.cumsum(steps), 10)[: len(T)]  # a new speed each second
        noisy.append(("right", T, np.cumsum(v) * DT))
    q = cv_deviation_predictability(_ego_set(noisy))["changes"]
    assert q["r2"] < 0.15 and q["residual_sd"] > 0.9 * q["sd"]
    with pytest.raises(ValueError, match="unknown grid"):
        cv_deviation_predictability(_ego_set(readable), horizon=4.0)


def test_after_crossing_motion_counts_reversals_overshoots_and_returns():
    """Four changes observed 3 s past their crossing: a plain move (over by t = 1 s), the same
    one going 0.6 m further and back, one that returns 1 m towards its origin lane, and a plain
    move to the other side; a keep and a change seen for 2 s only are left out."""
    t = np.round(np.arange(-5.0, 5.0 + 1e-9, DT), 6)
    q = lambda u: np.where(u <= 0, 0.0, np.where(u >= 1, 1.0, 10 * u**3 - 15 * u**4 + 6 * u**5))
    plain = 3.7 * q((t + 3) / 4)
    bump = 0.6 * np.where((t > 1) & (t < 3), np.sin(np.pi * (t - 1) / 2) ** 2, 0.0)
    back = plain - 1.0 * q(t - 1.5)
    short = t <= 2.0
    tracks = [
        ("left", t, plain),
        ("left", t, plain + bump),
        ("left", t, back),
        ("right", t, -plain),
        ("keep", t, 0 * t),
        ("left", t[short], plain[short]),
    ]
    r = after_crossing_motion(_ego_set(tracks))
    assert r["n"] == 4
    assert r["reversal"] == 0.5 and r["overshoot"] == 0.5 and r["back"] == 0.25
    on = 3.7 * (1 - float(q(np.array(0.75))))  # the plain move's shift from t = 0 to its end
    assert r["shift_p90"] == pytest.approx(on, abs=1e-6)  # three of the four end there
    assert r["shift_p10"] < 0
    assert after_crossing_motion(_ego_set(tracks[4:]))["n"] == 0


def test_peak_lateral_acceleration_of_a_quintic_move_is_5_77_w_over_d2():
    """A minimum-jerk move of w metres over d seconds peaks at 10 sqrt(3) / 3 w / d^2 of lateral
    acceleration; a one-frame jump of the lateral speed shows as jump / dt."""
    w, d = 3.6, 6.0
    t = np.arange(0, 61) * DT
    tau = t / d
    vx = w / d * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)  # [61] lateral speed
    got = peak_lateral_acceleration(vx)
    assert got == pytest.approx(10 * np.sqrt(3) / 3 * w / d**2, rel=0.02)
    jumped = vx.copy()
    jumped[30:] += 0.3
    assert peak_lateral_acceleration(jumped) == pytest.approx(0.3 / DT, rel=0.2)
    sm = samples([vx, jumped], np.array([8.0, 8.0]))
    np.testing.assert_allclose(
        sm["peak_lateral_acceleration"], [got, peak_lateral_acceleration(jumped)]
    )


def test_transfer_of_the_history_future_link():
    """``cv_deviation_transfer`` fits the regression on the simulator and scores it on real
    data: a set scored against itself transfers (its real error is its simulated one), and a
    set whose futures follow another law from the same histories does not."""
    from arnp_pyro.data.stats import cv_deviation_transfer

    a = np.linspace(0.01, 0.1, 12)
    sim = _ego_set([("right", T, v * T**2) for v in a])  # deviation 10.5 a, read from the history
    same = cv_deviation_transfer(sim, sim)["changes"]
    assert same["n_sim"] == same["n_real"] == 12 * 13
    assert same["sim_rmse"] < 0.1 * same["real_sd"]
    assert same["real_rmse"] == pytest.approx(same["sim_rmse"], rel=0.5, abs=0.01)
    # the same histories up to t = 0, then a lateral speed that keeps growing: a cubic
    other = _ego_set([("right", T, v * T**2 + 0.02 * np.maximum(T, 0.0) ** 3) for v in a])
    moved = cv_deviation_transfer(sim, other)["changes"]
    assert moved["real_rmse"] > 3 * same["real_rmse"] + 0.05, moved


def test_velocity_noise_measures_jitter_and_consistency():
    """Velocities that are the positions' backward differences are consistent (RMS 0); a
    jitter of +-0.05 m/s alternating frame to frame gives a change of 0.1 m/s every frame."""
    import pandas as pd

    from arnp_pyro.data import ScenarioSet
    from arnp_pyro.data.schema import causal_diff, scenario_row
    from arnp_pyro.data.stats import velocity_noise

    n = 50
    t = np.arange(n) * 0.1
    x, y = 0.5 * t, 20.0 * t
    rows = []
    for sid, jitter in (("a", 0.0), ("b", 0.05)):
        vx = causal_diff(x) + jitter * (-1.0) ** np.arange(n)
        rows.append(pd.DataFrame({"scenario_id": sid, "agent_id": 1, "is_ego": True,
                                  "frame": np.arange(n), "t": t, "x": x, "y": y, "vx": vx,
                                  "vy": causal_diff(y), "ax": 0.0, "ay": 0.0, "length": 4.5,
                                  "width": 1.8, "lane_id": 1}))  # fmt: skip
    sc = pd.DataFrame([scenario_row(s, "keep", "test", "test") for s in ("a", "b")])
    clean = velocity_noise(ScenarioSet(rows[0], sc.iloc[:1]))
    assert clean["vx_vs_dx_rms"] < 1e-9 and clean["vy_vs_dy_rms"] < 1e-9
    noisy = velocity_noise(ScenarioSet(rows[1], sc.iloc[1:].reset_index(drop=True)))
    assert noisy["dvx_p99"] == pytest.approx(0.1, abs=1e-9)
    assert noisy["dvx_sd"] == pytest.approx(0.1, abs=0.003)
    assert noisy["dvy_sd"] < 1e-9
