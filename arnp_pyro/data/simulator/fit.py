"""The simulator fitted to a real set (``arnp simulate --like DATA``).

:func:`fit_simulator` reads the *training split* of a real :class:`ScenarioSet` (nothing of its
validation or test scenarios) and returns the :class:`SimConfig` whose simulated scenarios are
closest to it, with the fit's report: the two-sample Kolmogorov-Smirnov distance of each
statistic of :func:`like_statistics`, simulated against real, before (the default config) and
after (the fitted one), each on scenarios simulated apart from those of the search.

Two steps. *Read off*: the lane width and number of lanes (the scenarios' geometry), the
shares of keeps and of left changes, the traffic regime (congested ``i80`` below a median ego
speed of 10 m/s, else ``us101``) and the range of the origin lane's speed (quantiles of the
scenarios' mean ego speed). *Searched* (Optuna's TPE sampler, seeded): the lane-change
duration (median, spread), the drivers' time headway (the gaps), the in-lane weaving and the
spread of where a change ends, minimising the mean K-S distance over the statistics the real
set has (a set without neighbours has no gaps or density).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ..schema import LANE_WIDTH
from ..stats import ks_statistics, lane_change_samples, samples
from .config import SimConfig
from .run import simulate

__all__ = ["like_statistics", "change_windows", "fit_simulator", "SimFit", "LIKE_STATISTICS"]

LIKE_STATISTICS = (
    "peak_lateral_speed",  # m/s, of each lane change
    "shift_duration_10_90",  # s, of each lane change
    "lateral_shift",  # m, of each lane change
    "peak_lateral_acceleration",  # m/s^2, of each lane change
    "longitudinal_speed",  # m/s, the ego's over its frames
    "keep_lateral_speed",  # m/s, |lateral speed| of the ego on lane keeps (its weaving)
    "front_gap",  # m, bumper to bumper to the vehicle ahead in the ego's lane, every second
    "neighbour_density",  # vehicles within 50 m ahead or behind the ego, every second
)
WINDOW_S = 5.0  # s either side of the crossing: the stretch of a change that is measured
DENSITY_RANGE_M = 50.0
GAP_MAX_M = 150.0
# the searched settings, in groups, each fitted against the statistics it moves (the
# duration's median is that at 7.5 m/s; ``duration_speed_exponent`` how it scales with speed)
GROUPS = (
    (("lc_duration_median", "lc_duration_sigma", "duration_speed_exponent", "final_offset_sd"),
     ("peak_lateral_speed", "shift_duration_10_90", "lateral_shift", "peak_lateral_acceleration")),
    (("headway_scale",), ("front_gap", "neighbour_density")),
    (("weave_sd_median",), ("keep_lateral_speed",)),
)  # fmt: skip
SEARCH_KEEP_FRACTION = 0.2  # the search's share of keeps: most scenarios give a change to measure


def _every_second(tr):
    """The rows of ``tr`` at whole seconds of ``t``."""
    t = tr["t"].to_numpy()
    return tr[np.abs(t - np.round(t)) < 1e-6]


def _neighbour_statistics(sset) -> dict:
    """Front gaps and neighbour counts around the ego, at whole seconds (empty arrays for a set
    without neighbours)."""
    tr = _every_second(sset.tracks)
    ego = tr[tr["is_ego"]][["scenario_id", "frame", "y", "lane_id"]]
    oth = tr[~tr["is_ego"]][["scenario_id", "frame", "y", "length", "lane_id"]]
    if not len(oth):
        return {"front_gap": np.array([]), "neighbour_density": np.array([])}
    m = oth.merge(ego, on=["scenario_id", "frame"], suffixes=("", "_ego"))
    dy = m["y"] - m["y_ego"]
    near = (dy.abs() <= DENSITY_RANGE_M).groupby([m["scenario_id"], m["frame"]]).sum()
    counts = near.reindex(ego.set_index(["scenario_id", "frame"]).index, fill_value=0)
    gap = dy - m["length"]
    ahead = (m["lane_id"] == m["lane_id_ego"]) & (m["lane_id"] >= 0) & (dy > 0) & (gap < GAP_MAX_M)
    gaps = gap[ahead].groupby([m.loc[ahead, "scenario_id"], m.loc[ahead, "frame"]]).min()
    return {"front_gap": gaps.to_numpy(float), "neighbour_density": counts.to_numpy(float)}


def change_windows(sset) -> np.ndarray:
    """[n, 2] the first and last ``t`` of the ego's track of each lane change of ``sset``: how
    much of each change a real set saw (recordings cut tracks short)."""
    tr = sset.tracks
    changes = sset.scenarios.loc[sset.scenarios["kind"] != "keep", "scenario_id"]
    e = tr[tr["is_ego"] & tr["scenario_id"].isin(changes)]
    return e.groupby("scenario_id", sort=True)["t"].agg(["min", "max"]).to_numpy(float)


def _change_sequences(sset, windows=None) -> list:
    """The ego's lateral speed over -5..5 s of each change of ``sset``, the ``k``-th change cut
    to ``windows[k % len(windows)]`` where windows are given (a real set's
    :func:`change_windows`), so that simulated changes are seen as much as real ones were."""
    seqs, _ = lane_change_samples(sset, WINDOW_S)
    if windows is None or not len(windows):
        return seqs
    tr = sset.tracks
    changes = sset.scenarios.loc[sset.scenarios["kind"] != "keep", "scenario_id"]
    e = tr[tr["is_ego"] & tr["scenario_id"].isin(changes)]
    out = []
    for k, (_, g) in enumerate(e.groupby("scenario_id", sort=False)):
        lo, hi = windows[k % len(windows)]
        t = g["t"].to_numpy()
        keep = (t >= max(lo, -WINDOW_S) - 1e-9) & (t <= min(hi, WINDOW_S) + 1e-9)
        if keep.sum() >= 5:
            out.append(g["vx"].to_numpy()[keep])
    return out


def like_statistics(sset, windows=None) -> dict:
    """{statistic of :data:`LIKE_STATISTICS`: samples (array)} of a scenario set: the lane
    changes' profiles (:func:`~arnp_pyro.data.stats.samples`, each change cut to ``windows``
    as in :func:`_change_sequences`), the ego's speed, its weaving on lane keeps, and the gaps
    and density of the traffic around it."""
    tr = sset.tracks
    speeds = tr.loc[tr["is_ego"], "vy"].to_numpy(float)
    seqs = _change_sequences(sset, windows)
    out = samples(seqs, speeds) if seqs else {}
    keeps = sset.scenarios.loc[sset.scenarios["kind"] == "keep", "scenario_id"]
    e = tr[tr["is_ego"] & tr["scenario_id"].isin(keeps)]
    out["keep_lateral_speed"] = np.abs(e["vx"].to_numpy(float))
    out["longitudinal_speed"] = speeds
    out.update(_neighbour_statistics(sset))
    return {k: out[k] for k in LIKE_STATISTICS if k in out and len(out[k])}


@dataclass
class SimFit:
    """The fitted config and the fit's report."""

    config: SimConfig
    read_off: dict  # the settings read off the real training split
    searched: dict  # the settings the search chose
    ks_before: dict  # {statistic: K-S distance} of the default config
    ks_after: dict  # of the fitted config
    n_real: dict  # {statistic: samples of the real training split}
    n_train_scenarios: int
    trials: int

    def table(self) -> str:
        from arnp_pyro.tables import markdown_table, num

        rows = [[k, str(self.n_real[k]), num(self.ks_before.get(k), 3), num(self.ks_after[k], 3)]
                for k in self.ks_after]  # fmt: skip
        rows.append(["mean", "", num(np.mean(list(self.ks_before.values())), 3),
                     num(np.mean(list(self.ks_after.values())), 3)])  # fmt: skip
        head = ("statistic", "real samples", "K-S default", "K-S fitted")
        return "\n".join(markdown_table(head, rows))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["config"] = asdict(self.config)
        return d


def _read_off(train) -> dict:
    """The settings read directly off the real training split."""
    sc = train.scenarios
    geo = sc[sc["lane_width"] > 0]
    kinds = sc["kind"].value_counts()
    n_changes = int(kinds.get("left", 0) + kinds.get("right", 0))
    ego = train.tracks[train.tracks["is_ego"]]
    mean_speed = ego.groupby("scenario_id")["vy"].mean().to_numpy(float)
    lo, hi = np.quantile(mean_speed, [0.1, 0.9])
    out = {
        "regime": "i80" if np.median(mean_speed) < 10.0 else "us101",
        "lane_width": float(np.clip(geo["lane_width"].median(), 2.5, 5.0))
        if len(geo)
        else LANE_WIDTH,
        "lane_speed": (max(0.5, float(lo)), max(0.5, float(lo), float(hi))),
        "keep_fraction": float(kinds.get("keep", 0) / len(sc)),
        "left_fraction": float(kinds.get("left", 0) / n_changes) if n_changes else 0.5,
    }
    if len(geo) and geo["n_lanes"].max() > 0:
        # the simulated ego needs a lane beside it on either side, as the real ones had
        out["n_lanes"] = int(np.clip(round(geo["n_lanes"].median()), 2, 8))
    return out


def _distance(cfg: SimConfig, real: dict, windows) -> tuple[float, dict]:
    """(mean K-S distance, {statistic: distance}) of ``cfg``'s scenarios against ``real``."""
    sim = like_statistics(simulate(cfg), windows)
    ks = ks_statistics({k: sim[k] for k in real if k in sim}, real)
    ks.update({k: 1.0 for k in real if k not in sim})  # a statistic the simulation lacks
    return float(np.mean(list(ks.values()))), ks


def _search(base, names, ranges, real, windows, n_trials, seed, bar) -> dict:
    """The settings ``names`` (of ``ranges``) that bring ``base``'s scenarios closest to the
    statistics ``real``: Optuna's TPE sampler, seeded, every trial on the same draws."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    study.enqueue_trial({k: float(np.clip(getattr(base, k), *ranges[k][:2])) for k in names})

    def objective(trial) -> float:
        got = {k: trial.suggest_float(k, ranges[k][0], ranges[k][1], log=ranges[k][2])
               for k in names}  # fmt: skip
        bar.update(1)
        return _distance(replace(base, **got), real, windows)[0]

    study.optimize(objective, n_trials=n_trials)
    return dict(study.best_params)


def fit_simulator(
    sset,
    n_trials: int = 30,
    n_scenarios: int = 120,
    seed: int = 0,
    progress: bool = False,
) -> SimFit:
    """Fit the simulator to the training split of ``sset`` (see the module's docstring).

    Each group of settings gets ``n_trials`` search trials (the first the default's values);
    each trial simulates ``n_scenarios`` scenarios with ``seed``;
    the report's distances are of ``2 * n_scenarios`` scenarios simulated with ``seed + 1``
    (both at the search's share of keeps, :data:`SEARCH_KEEP_FRACTION`)."""
    from tqdm.auto import tqdm

    if n_trials < 1 or n_scenarios < 10:
        raise ValueError(f"n_trials must be >= 1 and n_scenarios >= 10, got {n_trials}, "
                         f"{n_scenarios}")  # fmt: skip
    train = sset.split("train")
    windows = change_windows(train)
    windows = windows[np.random.default_rng(seed).permutation(len(windows))]
    real = like_statistics(train)
    known = _read_off(train)
    base = SimConfig(n_scenarios=n_scenarios, seed=seed,
                     **{**known, "keep_fraction": SEARCH_KEEP_FRACTION})  # fmt: skip
    lc = real.get("shift_duration_10_90")
    # a quintic move covers 10 % to 90 % of its shift in 0.51 of its duration
    guess = float(np.median(lc)) / 0.51 if lc is not None and len(lc) else base.lc_duration_median
    speed = float(np.median(real["longitudinal_speed"]))
    guess *= (max(speed, 1.0) / 7.5) ** -base.duration_speed_exponent

    ranges = {
        "lc_duration_median": (0.5 * guess, 2.0 * guess, False),
        "lc_duration_sigma": (0.1, 0.8, False),
        "duration_speed_exponent": (-1.0, 0.5, False),
        "final_offset_sd": (0.0, 0.8, False),
        "headway_scale": (0.4, 2.5, True),
        "weave_sd_median": (0.005, 0.2, True),
    }
    searched: dict = {}
    groups = [g for g in GROUPS if any(k in real for k in g[1])]
    with tqdm(total=n_trials * len(groups), disable=not progress, desc="fitting") as bar:
        for names, stats in groups:  # each group of settings against its own statistics
            searched.update(_search(replace(base, **searched), names, ranges,
                                    {k: real[k] for k in stats if k in real}, windows,
                                    n_trials, seed, bar))  # fmt: skip
    fitted = replace(base, **searched, n_scenarios=200, keep_fraction=known["keep_fraction"])
    # both checked on the search's share of keeps, so that each has changes enough to measure
    check = dict(n_scenarios=2 * n_scenarios, seed=seed + 1, keep_fraction=SEARCH_KEEP_FRACTION)
    _, before = _distance(SimConfig(**check), real, windows)
    _, after = _distance(replace(fitted, **check), real, windows)
    return SimFit(
        config=fitted,
        read_off=known,
        searched=searched,
        ks_before=before,
        ks_after=after,
        n_real={k: len(v) for k, v in real.items()},
        n_train_scenarios=len(train),
        trials=n_trials,
    )
