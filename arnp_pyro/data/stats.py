"""Lane-change statistics computed the same way on simulated and on real data.

* peak absolute lateral speed (m/s) of each lane change;
* 10 %-90 % lateral-shift duration (s): the time between the lateral position first covering
  10 % and first covering 90 % of the total shift (positions integrated from ``vx`` at 10 Hz,
  the shift measured between the means of the first and last 0.5 s);
* total lateral shift (m) of each lane change: between the means of the first and last 0.5 s,
  as above (where in the target lane the move ends, and how far it got in the sequence);
* longitudinal speed (m/s) over all frames;
* peak absolute lateral acceleration (m/s^2) of each lane change, from the lateral speed's
  frame-to-frame differences: how smooth a move is (real I-80 changes: 0.31 / 0.54 / 0.78,
  p10 / p50 / p90). Reported beside the four above, which :data:`MARGINALS` names (the ones
  the simulator is held to);
* the lateral deviation from constant velocity (m) at a lead time (3 s by default), by
  manoeuvre phase (:func:`cv_deviation_samples`): the part of the lateral motion that every
  learned forecaster has to predict, read without any model.
"""

from __future__ import annotations

import numpy as np

from arnp_pyro.tables import markdown_table, num

from .schema import DT, LANE_WIDTH

__all__ = [
    "sequence_stats",
    "lateral_shift",
    "peak_lateral_acceleration",
    "summarise",
    "compare_table",
    "samples",
    "lane_change_samples",
    "ks_statistics",
    "net_shift_lanes",
    "shift_class",
    "shift_classes",
    "SHIFT_CLASSES",
    "cv_deviation_samples",
    "cv_deviation_table",
    "cv_t0_ranges",
    "cv_deviation_predictability",
    "cv_deviation_transfer",
    "after_crossing_motion",
    "velocity_noise",
    "MARGINALS",
]

# the marginal statistics a simulator is held to (K-S at most 0.15 against the real changes);
# :func:`samples` also gives the peak lateral acceleration, reported beside them
MARGINALS = ("peak_lateral_speed", "shift_duration_10_90", "lateral_shift", "longitudinal_speed")

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


def _end_means(x: np.ndarray, dt: float) -> tuple[float, float]:
    """Means of the positions ``x`` over their first and their last 0.5 s."""
    k = min(max(1, int(round(0.5 / dt))), len(x))
    return float(x[:k].mean()), float(x[-k:].mean())


def _shift(vx: np.ndarray, dt: float) -> tuple[np.ndarray, float, float]:
    """(positions integrated from ``vx``, mean of the first 0.5 s, shift to the last 0.5 s)."""
    x = np.concatenate([[0.0], np.cumsum(vx) * dt])
    x0, x1 = _end_means(x, dt)
    return x, x0, x1 - x0


def sequence_stats(vx: np.ndarray, dt: float = 0.1) -> tuple[float, float]:
    """(peak |lateral speed|, 10-90 % shift duration) of one lane-change sequence."""
    vx = np.asarray(vx, dtype=float)
    x, x0, shift = _shift(vx, dt)
    if abs(shift) < 1e-6:
        return float(np.abs(vx).max()), float("nan")
    frac = (x - x0) / shift
    i10 = np.flatnonzero(frac >= 0.1)
    i90 = np.flatnonzero(frac >= 0.9)
    dur = (i90[0] - i10[0]) * dt if len(i10) and len(i90) else float("nan")
    return float(np.abs(vx).max()), float(dur)


def lateral_shift(vx: np.ndarray, dt: float = 0.1) -> float:
    """|total lateral shift| (m) of one sequence: the mean position of its last 0.5 s minus that
    of its first 0.5 s (positions integrated from ``vx``, as in :func:`sequence_stats`)."""
    return float(abs(_shift(np.asarray(vx, dtype=float), dt)[2]))


def peak_lateral_acceleration(vx: np.ndarray, dt: float = 0.1) -> float:
    """Largest |frame-to-frame change of the lateral speed| / ``dt`` (m/s^2) of one sequence."""
    vx = np.asarray(vx, dtype=float)
    return float(np.abs(np.diff(vx)).max() / dt) if len(vx) > 1 else float("nan")


def samples(sequences_vx: list[np.ndarray], speeds: np.ndarray, dt: float = 0.1) -> dict:
    """Per-change peak lateral speeds, shift durations, total shifts and peak lateral
    accelerations, and the speeds (arrays)."""
    peaks, durs = zip(*(sequence_stats(v, dt) for v in sequences_vx), strict=True)
    durs = np.asarray(durs)
    acc = np.asarray([peak_lateral_acceleration(v, dt) for v in sequences_vx])
    return {
        "peak_lateral_speed": np.asarray(peaks),
        "shift_duration_10_90": durs[np.isfinite(durs)],
        "lateral_shift": np.asarray([lateral_shift(v, dt) for v in sequences_vx]),
        "longitudinal_speed": np.asarray(speeds, dtype=float),
        "peak_lateral_acceleration": acc[np.isfinite(acc)],
    }


def lane_change_samples(sset, window_s: float = 5.0) -> tuple[list[np.ndarray], np.ndarray]:
    """(ego lateral-velocity sequences over -window..+window s of each change, ego speeds)."""
    tr = sset.tracks
    e = tr[tr["is_ego"]]
    changes = set(sset.scenarios.loc[sset.scenarios["kind"] != "keep", "scenario_id"])
    e = e[e["scenario_id"].isin(changes)]
    seqs = []
    for _, g in e.groupby("scenario_id", sort=False):
        tt = g["t"].to_numpy()
        seqs.append(g["vx"].to_numpy()[(tt >= -window_s) & (tt <= window_s)])
    return seqs, e["vy"].to_numpy()


def ks_statistics(sim: dict, real: dict) -> dict:
    """Two-sample Kolmogorov-Smirnov statistic of each statistic (arrays from :func:`samples`)."""
    from scipy.stats import ks_2samp

    return {k: float(ks_2samp(sim[k], real[k]).statistic) for k in sim}


def summarise(sequences_vx: list[np.ndarray], speeds: np.ndarray, dt: float = 0.1) -> dict:
    """Quantiles of each statistic of :func:`samples` over a set of lane changes."""
    sm = samples(sequences_vx, speeds, dt)

    def q(a):
        return {f"p{int(p * 100)}": float(np.quantile(a, p)) for p in QUANTILES}

    return {"n_sequences": len(sequences_vx), **{k: q(v) for k, v in sm.items()}}


def compare_table(sim: dict, real: dict | None) -> str:
    """Markdown table of simulated statistics beside real ones (p10/p25/p50/p75/p90)."""
    names = {
        "peak_lateral_speed": "peak |lateral speed| (m/s)",
        "shift_duration_10_90": "10-90% lateral-shift duration (s)",
        "lateral_shift": "total lateral shift (m)",
        "longitudinal_speed": "longitudinal speed (m/s)",
        "peak_lateral_acceleration": "peak |lateral acceleration| (m/s^2)",
    }
    qs = ("p10", "p25", "p50", "p75", "p90")
    rows = [
        [label, f"{src} (n={d['n_sequences']})", *(num(d[key][p], 2) for p in qs)]
        for key, label in names.items()
        for src, d in (("simulated", sim), ("real", real))
        if d is not None
    ]
    return "\n".join(markdown_table(("statistic", "source", *qs), rows))


def net_shift_lanes(sset) -> dict:
    """Each lane change's net lateral shift in lane widths, signed so that the labelled
    direction is positive: about 1 for a clean change, under 0.5 for one that (in the data)
    hardly moves, above 1.5 for a double change, negative for one that moves the other way.
    The shift is between the ego's mean position over its first and last 0.5 s; the lane width
    is the scenario's, or :data:`~arnp_pyro.data.schema.LANE_WIDTH` where the set has no
    geometry."""
    sc = sset.scenarios.set_index("scenario_id")
    tr = sset.tracks
    e = tr[tr["is_ego"] & tr["scenario_id"].isin(sc.index[sc["kind"] != "keep"])]
    out = {}
    for sid, g in e.groupby("scenario_id", sort=False):
        x0, x1 = _end_means(g.sort_values("frame")["x"].to_numpy(), DT)
        width = float(sc.at[sid, "lane_width"]) or LANE_WIDTH
        sign = -1.0 if sc.at[sid, "kind"] == "left" else 1.0
        out[sid] = sign * (x1 - x0) / width
    return out


SHIFT_CLASSES = ("one_lane", "under_half_lane", "over_1_5_lanes", "wrong_direction")


def shift_class(lanes: float) -> str:
    """The class of a net shift of :func:`net_shift_lanes`: ``one_lane`` (0.5-1.5 lane widths
    in the labelled direction), ``under_half_lane``, ``over_1_5_lanes`` or ``wrong_direction``
    (half a lane or more the other way)."""
    if lanes <= -0.5:
        return "wrong_direction"
    if lanes < 0.5:
        return "under_half_lane"
    return "one_lane" if lanes <= 1.5 else "over_1_5_lanes"


def shift_classes(sset) -> dict:
    """Counts of the lane changes of ``sset`` in each :func:`shift_class`."""
    got = [shift_class(v) for v in net_shift_lanes(sset).values()]
    return {c: got.count(c) for c in SHIFT_CLASSES}


def _slope(t, x) -> float:
    """Least-squares slope of ``x`` on ``t``."""
    tc = t - t.mean()
    return float((tc * (x - x.mean())).sum() / (tc * tc).sum())


def _cv_deviations(t, x, kind, c) -> list[tuple[str, float, float, tuple]]:
    """(phase, t0, deviation, history features) of each forecast time of one ego track (``c``:
    the settings of :func:`cv_deviation_samples`). The features, read from the history alone,
    are the constant-velocity slope, its change over the last second, the change over the
    second before that, and the displacement over the history, all signed towards the change."""
    from .tasks import phase_of

    order = np.argsort(t)
    sign = -1.0 if kind == "left" else 1.0
    t, x = t[order], sign * x[order]
    k = max(2, int(round(c["window_s"] / DT)) + 1)
    lead = int(round(c["lead_s"] / DT))
    hist = max(int(round(c["history_s"] / DT)), 2 * int(round(1.0 / DT)) + k - 1)
    step = max(1, int(round(c["step_s"] / DT)))
    one = int(round(1.0 / DT))
    out = []
    # a t0 needs a full history and the frame at t0 + lead; the grid is that of the task builder
    for i in range(hist, len(t) - lead, step):
        v0, v1, v2 = (
            _slope(t[j - k + 1 : j + 1], x[j - k + 1 : j + 1]) for j in (i, i - one, i - 2 * one)
        )
        dev = x[i + lead] - (x[i] + v0 * (t[i + lead] - t[i]))
        feats = (v0, v0 - v1, v1 - v2, x[i] - x[i - hist])
        out.append((phase_of(kind, float(t[i]), c["horizon_s"]), float(t[i]), float(dev), feats))
    return out


def _cv_rows(sset, lead_s, history_s, horizon_s, step_s, window_s, t0_range=None) -> dict:
    """{phase: [(deviation, features, t0)]} of every ego track of ``sset``."""
    for name, v in (("lead_s", lead_s), ("history_s", history_s), ("step_s", step_s),
                    ("window_s", window_s)):  # fmt: skip
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    c = dict(lead_s=lead_s, history_s=history_s, horizon_s=horizon_s, step_s=step_s,
             window_s=window_s)  # fmt: skip
    kinds = sset.scenarios.set_index("scenario_id")["kind"]
    tr = sset.tracks
    got: dict[str, list] = {}
    for sid, g in tr[tr["is_ego"]].groupby("scenario_id", sort=False):
        rows = _cv_deviations(g["t"].to_numpy(float), g["x"].to_numpy(float), kinds[sid], c)
        for phase, t0, dev, feats in rows:
            lo, hi = (t0_range or {}).get(phase, (-np.inf, np.inf))
            if lo - 1e-9 <= t0 <= hi + 1e-9:
                got.setdefault(phase, []).append((dev, feats, t0))
    return got


def cv_deviation_samples(
    sset,
    lead_s: float = 3.0,
    history_s: float = 3.0,
    horizon_s: float = 4.0,
    step_s: float = 0.5,
    window_s: float = 0.5,
    t0_range: dict | None = None,
) -> dict:
    """The ego's lateral position ``lead_s`` after each forecast time minus its constant-velocity
    extrapolation, by phase (``before``, ``crossing``, ``after``, ``keep``; arrays, m).

    The velocity is the least-squares slope of the last ``window_s`` of positions, as in the
    constant-velocity baseline; forecast times are every ``step_s`` with ``history_s`` of history
    (the task builder's evaluation grid), the phase that of
    :func:`~arnp_pyro.data.tasks.phase_of` for ``horizon_s``. Deviations are signed towards the
    change (positive: further than constant velocity in the direction of the change; keeps as
    recorded). ``t0_range`` {phase: (lo, hi)} keeps only the forecast times in range, so that two
    sets whose sequences cover different stretches around the crossing are compared on the same
    stretch (:func:`cv_t0_ranges`).
    """
    rows = _cv_rows(sset, lead_s, history_s, horizon_s, step_s, window_s, t0_range)
    return {p: np.asarray([r[0] for r in v]) for p, v in rows.items()}


def cv_t0_ranges(sset, lead_s: float = 3.0, history_s: float = 3.0, horizon_s: float = 4.0,
                 step_s: float = 0.5, window_s: float = 0.5) -> dict:  # fmt: skip
    """{phase: (earliest, latest forecast time)} of :func:`cv_deviation_samples` on ``sset``."""
    rows = _cv_rows(sset, lead_s, history_s, horizon_s, step_s, window_s)
    return {p: (min(r[2] for r in v), max(r[2] for r in v)) for p, v in rows.items()}


# the forecast grid of the predictability regressions (that of :func:`cv_deviation_samples`)
_CV_GRID = dict(history_s=3.0, horizon_s=4.0, step_s=0.5, window_s=0.5)
MIN_PREDICTABILITY_N = 100  # forecasts of a phase, at the least, for its regression
RIDGE = 10.0  # ridge penalty of the regression, on standardised features


def _quadratic(f: np.ndarray) -> np.ndarray:
    """[n, 1 + m + m (m + 1) / 2]: a constant, the features and their pairwise products."""
    m = f.shape[1]
    cols = [np.ones(len(f))] + [f[:, a] for a in range(m)]
    cols += [f[:, a] * f[:, b] for a in range(m) for b in range(a, m)]
    return np.stack(cols, 1)


def _ridge(f: np.ndarray, y: np.ndarray):
    """The regression of :func:`cv_deviation_predictability` fitted on features ``f`` [n, 4]
    and deviations ``y`` [n]: a function of features [m, 4] -> predictions [m]."""
    mu, sd = f.mean(0), f.std(0) + 1e-9  # standardised on the fitted forecasts
    X = _quadratic((f - mu) / sd)
    pen = RIDGE * np.eye(X.shape[1])
    pen[0, 0] = 0.0  # the constant is not shrunk
    w = np.linalg.solve(X.T @ X + pen, X.T @ y)
    return lambda g: _quadratic((np.asarray(g, dtype=float) - mu) / sd) @ w


def _features(v: list) -> tuple[np.ndarray, np.ndarray]:
    """(deviations [n], features [n, 4]) of :func:`_cv_rows`' rows."""
    return np.asarray([r[0] for r in v]), np.asarray([r[1] for r in v], dtype=float).reshape(-1, 4)


def cv_deviation_transfer(
    sim, real, lead_s: float = 3.0, t0_range: dict | None = None, seed: int = 0
) -> dict:
    """Does the simulator's link from history to future hold on real data? By phase and over
    the lane changes: {phase: {n_sim, n_real, sim_rmse, real_rmse, real_sd}}.

    The regression of :func:`cv_deviation_predictability` is fitted on half of ``sim``'s
    forecasts (drawn with ``seed``) and scored, as the root mean square error of the deviation,
    on the other half (``sim_rmse``) and on every forecast of ``real`` (``real_rmse``; the
    bias counts). A forecaster trained on a simulator makes errors about ``real_rmse`` on real
    data where ``sim_rmse`` is what it was trained to expect: ``real_rmse / sim_rmse`` is its
    overconfidence, model-free. ``real_rmse`` above ``real_sd`` (the real deviations' spread)
    says that the simulator's link predicts the real futures worse than their mean does.
    ``t0_range`` selects ``sim``'s forecast times (:func:`cv_t0_ranges` of ``real`` matches
    them); phases with fewer than :data:`MIN_PREDICTABILITY_N` simulated forecasts are left out.
    """
    c = dict(lead_s=lead_s, **_CV_GRID)
    here, there = _cv_rows(sim, t0_range=t0_range, **c), _cv_rows(real, **c)
    for rows in (here, there):
        rows["changes"] = [r for p, v in rows.items() if p != "keep" for r in v]
    out = {}
    for name, v in here.items():
        if len(v) < MIN_PREDICTABILITY_N or not there.get(name):
            continue
        y, f = _features(v)
        yr, fr = _features(there[name])
        idx = np.random.default_rng(seed).permutation(len(y))
        fit_on, score_on = idx[: len(y) // 2], idx[len(y) // 2 :]
        predict = _ridge(f[fit_on], y[fit_on])
        out[name] = {
            "n_sim": len(y),
            "n_real": len(yr),
            "sim_rmse": float(np.sqrt(np.mean((y[score_on] - predict(f[score_on])) ** 2))),
            "real_rmse": float(np.sqrt(np.mean((yr - predict(fr)) ** 2))),
            "real_sd": float(yr.std()),
        }
    return out


def cv_deviation_predictability(
    sset, lead_s: float = 3.0, t0_range: dict | None = None, seed: int = 0, **grid
) -> dict:
    """How much of the deviation of :func:`cv_deviation_samples` the history predicts, by phase
    and over the lane changes (``changes``): {phase: {n, sd, residual_sd, r2}}.

    A ridge regression (penalty :data:`RIDGE`), quadratic in the four standardised history
    features of each forecast (constant-velocity slope, its change over the last second and over
    the second before, displacement over the history), is fitted on one half of the forecasts
    and scored on the other, both ways (halves drawn with ``seed``); phases with fewer than
    :data:`MIN_PREDICTABILITY_N` forecasts are left out. ``residual_sd`` is the spread that no
    forecaster reading those features removes: a simulator whose residual spread is smaller than
    the real one's makes the future easier to read from the past than it is. ``grid``: the
    ``history_s``, ``horizon_s``, ``step_s``, ``window_s`` of :func:`cv_deviation_samples`.
    """
    c = dict(_CV_GRID)
    unknown = sorted(set(grid) - set(c))
    if unknown:
        raise ValueError(f"unknown grid settings {unknown}; known: {sorted(c)}")
    rows = _cv_rows(sset, lead_s, t0_range=t0_range, **{**c, **grid})
    changes = [r for p, v in rows.items() if p != "keep" for r in v]
    out = {}
    for name, v in (*rows.items(), ("changes", changes)):
        y, f = _features(v)
        if len(y) < MIN_PREDICTABILITY_N:
            continue
        idx = np.random.default_rng(seed).permutation(len(y))
        halves = (idx[: len(y) // 2], idx[len(y) // 2 :])
        res = []
        for fit_on, score_on in (halves, halves[::-1]):
            res.append(y[score_on] - _ridge(f[fit_on], y[fit_on])(f[score_on]))
        r = np.concatenate(res)
        r2 = float(1 - r.var() / y.var()) if y.var() > 0 else float("nan")
        out[name] = {"n": len(y), "sd": float(y.std()), "residual_sd": float(r.std()), "r2": r2}
    return out


def cv_deviation_table(sim: dict, real: dict | None, lead_s: float = 3.0) -> str:
    """Markdown table of :func:`cv_deviation_samples` by phase, simulated beside real (quantiles
    of the absolute deviation, and the K-S statistic of the signed ones where real is given)."""
    from scipy.stats import ks_2samp

    rows = []
    for phase in ("before", "crossing", "after", "keep"):
        for src, d in (("simulated", sim), ("real", real)):
            if d is None or phase not in d or not len(d[phase]):
                continue
            q = np.quantile(np.abs(d[phase]), QUANTILES)
            ks = ""
            if src == "simulated" and real is not None and len(real.get(phase, ())):
                ks = f"{ks_2samp(d[phase], real[phase]).statistic:.3f}"
            rows.append([phase, src, len(d[phase]), *(num(v, 2) for v in q), ks])
    header = ("phase", "source", "n",
              f"abs. deviation from constant velocity at {lead_s:g} s (m): p10", "p25", "p50",
              "p75", "p90", "K-S (signed)")  # fmt: skip
    return "\n".join(markdown_table(header, rows))


REVERSAL_SPEED = 0.05  # m/s: slower lateral motion has no direction to reverse
OVERSHOOT_M = 0.3  # m past where the ego is at the horizon


def after_crossing_motion(sset, horizon_s: float = 3.0, smooth_s: float = 0.5) -> dict:
    """How a lane change goes on in the ``horizon_s`` seconds after its crossing (t = 0), the
    stretch a forecast from the after phase must predict. Per change observed that long, signed
    along the change (the sign of its net lateral shift over the whole sequence):

    * ``reversal``: the share whose lateral speed (moving mean over ``smooth_s``) changes sign,
      counting only speeds above :data:`REVERSAL_SPEED`: the ego turns back or corrects;
    * ``overshoot``: the share that is more than :data:`OVERSHOOT_M` further along at some
      point than where it ends the stretch;
    * ``back``: the share that ends the stretch nearer the origin lane than at the crossing;
    * ``shift_p10`` / ``shift_p50`` / ``shift_p90``: quantiles of the shift over the stretch (m).

    Returns ``{"n": 0}`` when no change is observed that long."""
    kinds = sset.scenarios.set_index("scenario_id")["kind"]
    rev, over, shift = [], [], []
    for sid, g in sset.ego.groupby("scenario_id"):
        if kinds[sid] == "keep":
            continue
        t, x = g["t"].to_numpy(), g["x"].to_numpy()
        m = (t >= -1e-9) & (t <= horizon_s + 1e-9)
        if t.max() < horizon_s - 0.05 or m.sum() < 3:
            continue
        direction = np.sign(x[-1] - x[0]) or 1.0
        xs = direction * (x[m] - x[m][0])  # [n] m along the change since the crossing
        dt = float(np.median(np.diff(t[m])))
        k = max(1, int(round(smooth_s / dt)))
        v = np.diff(np.convolve(xs, np.ones(k) / k, mode="valid")) / dt  # [n - k]
        sign = np.sign(v[np.abs(v) > REVERSAL_SPEED])
        rev.append(bool((np.diff(sign) != 0).any()))
        over.append(bool(xs.max() - xs[-1] > OVERSHOOT_M))
        shift.append(float(xs[-1]))
    if not shift:
        return {"n": 0}
    q = np.quantile(shift, (0.1, 0.5, 0.9))
    return {
        "n": len(shift),
        "reversal": float(np.mean(rev)),
        "overshoot": float(np.mean(over)),
        "back": float(np.mean(np.array(shift) < 0)),
        "shift_p10": float(q[0]),
        "shift_p50": float(q[1]),
        "shift_p90": float(q[2]),
    }


def velocity_noise(sset) -> dict:
    """How noisy the ego's velocities are, over its consecutive frames: the sd and the 99th
    percentile of the frame-to-frame change of ``vx`` and ``vy`` (m/s), and their consistency
    with the positions, the RMS of ``vx`` (``vy``) against the backward difference of ``x``
    (``y``) (m/s)."""
    tr = sset.tracks
    e = tr[tr["is_ego"]].sort_values(["scenario_id", "frame"])
    sid, fr = e["scenario_id"].to_numpy(), e["frame"].to_numpy()
    same = (sid[1:] == sid[:-1]) & (np.diff(fr) == 1)
    out = {"frame_pairs": int(same.sum())}
    for p, v in (("x", "vx"), ("y", "vy")):
        vel = e[v].to_numpy()
        d = np.diff(vel)[same]
        fd = np.diff(e[p].to_numpy())[same] / DT
        avg = ((vel[1:] + vel[:-1]) / 2)[same]
        out[f"d{v}_sd"] = float(d.std()) if len(d) else float("nan")
        out[f"d{v}_p99"] = float(np.percentile(np.abs(d), 99)) if len(d) else float("nan")
        out[f"{v}_vs_d{p}_rms"] = (
            float(np.sqrt(np.mean((avg - fd) ** 2))) if len(d) else float("nan")
        )
    return out
