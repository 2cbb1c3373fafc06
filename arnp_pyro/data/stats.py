"""Lane-change statistics computed the same way on simulated and on real data.

* peak absolute lateral speed (m/s) of each lane change;
* 10 %-90 % lateral-shift duration (s): the time between the lateral position first covering
  10 % and first covering 90 % of the total shift (positions integrated from ``vx`` at 10 Hz,
  the shift measured between the means of the first and last 0.5 s);
* total lateral shift (m) of each lane change: between the means of the first and last 0.5 s,
  as above (where in the target lane the move ends, and how far it got in the sequence);
* longitudinal speed (m/s) over all frames.
"""

from __future__ import annotations

import numpy as np

from .schema import DT, LANE_WIDTH

__all__ = [
    "sequence_stats",
    "lateral_shift",
    "summarise",
    "compare_table",
    "samples",
    "lane_change_samples",
    "ks_statistics",
    "net_shift_lanes",
    "shift_class",
    "shift_classes",
    "SHIFT_CLASSES",
]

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


def samples(sequences_vx: list[np.ndarray], speeds: np.ndarray, dt: float = 0.1) -> dict:
    """Per-change peak lateral speeds, shift durations and total shifts, and the speeds (arrays)."""
    peaks, durs = zip(*(sequence_stats(v, dt) for v in sequences_vx), strict=True)
    durs = np.asarray(durs)
    return {
        "peak_lateral_speed": np.asarray(peaks),
        "shift_duration_10_90": durs[np.isfinite(durs)],
        "lateral_shift": np.asarray([lateral_shift(v, dt) for v in sequences_vx]),
        "longitudinal_speed": np.asarray(speeds, dtype=float),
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
    }
    lines = [
        "| statistic | source | p10 | p25 | p50 | p75 | p90 |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, label in names.items():
        for src, d in (("simulated", sim), ("real", real)):
            if d is None:
                continue
            v = d[key]
            lines.append(
                f"| {label} | {src} (n={d['n_sequences']}) | "
                + " | ".join(f"{v[p]:.2f}" for p in ("p10", "p25", "p50", "p75", "p90"))
                + " |"
            )
    return "\n".join(lines)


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
