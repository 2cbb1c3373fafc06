"""Figures: error against horizon, reliability, sharpness against calibration, learning curves,
fan charts of single forecasts (in the plane, and against time for every model), error against
horizon per manoeuvre phase, the paper's Fig. 4/5 and the intent histograms."""

from __future__ import annotations

import functools

import numpy as np

__all__ = [
    "plot_error_vs_horizon",
    "plot_reliability",
    "plot_reliability_diagram",
    "plot_sharpness_calibration",
    "plot_curve",
    "plot_curves_panel",
    "plot_fan_chart",
    "plot_fan_charts",
    "plot_error_by_phase",
    "lane_change_scene",
    "plot_lane_change_3d",
    "plot_trajectory_overlay",
    "plot_intent",
    "FIXED_TITLES",
]

#: matplotlib settings under which every figure here is drawn: titles at a fixed height above
#: their panel (no figure here has ticks on top), where matplotlib's automatic title position
#: measures every panel's ticks and labels at each draw (a quarter of a figure's time)
FIXED_TITLES = {"axes.titley": 1.0}


def _figure(fn):
    """A figure function drawn under :data:`FIXED_TITLES` (the caller's settings restored)."""

    @functools.wraps(fn)
    def draw(*args, **kwargs):
        import matplotlib

        with matplotlib.rc_context(FIXED_TITLES):
            return fn(*args, **kwargs)

    return draw


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@_figure
def plot_error_vs_horizon(metrics: dict, path, key="lateral_rmse", ylabel="lateral RMSE (m)"):
    """metrics: model -> horizon -> dict."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, per_h in metrics.items():
        hs = sorted(float(h) for h in per_h)
        ax.plot(
            hs,
            [per_h[h][key] if h in per_h else per_h[str(h)][key] for h in hs],
            marker="o",
            label=name,
        )
    ax.set_xlabel("horizon (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_reliability(coverage: dict, path, title="lateral coverage, pooled over 1-4 s"):
    """coverage: model -> {nominal: observed}."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="ideal")
    for name, cov in coverage.items():
        xs = sorted(cov)
        ax.plot(xs, [cov[x] for x in xs], marker="o", label=name)
    ax.set_xlabel("nominal central-interval coverage")
    ax.set_ylabel("observed coverage")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_reliability_diagram(curves: dict, levels, path, title: str | None = None):
    """Observed against nominal central-interval coverage, one panel per horizon, every model on
    each panel with the ideal line; ``curves``: model -> {"raw": {h: [observed per level]},
    "isotonic": {h: [...]}} (the recalibrated curve dashed beside the raw one)."""
    plt = _plt()
    hs = sorted({h for c in curves.values() for h in c.get("raw", {})}, key=float)
    if not hs:
        return
    fig, axes = plt.subplots(1, len(hs), figsize=(3.4 * len(hs), 4.4), sharey=True, squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, h in zip(axes[0], hs, strict=True):
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="ideal")
        for i, (name, c) in enumerate(curves.items()):
            col = colours[i % len(colours)]
            if h in c.get("raw", {}):
                ax.plot(levels, c["raw"][h], color=col, lw=1.5, label=name)
            if h in c.get("isotonic", {}):
                ax.plot(levels, c["isotonic"][h], color=col, lw=1, ls="--")
        ax.set_title(f"lateral, {float(h):g} s ahead", fontsize=9)
        ax.set_xlabel("nominal coverage")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("observed coverage")
    handles, labels = axes[0][0].get_legend_handles_labels()
    handles.append(plt.Line2D([], [], color="grey", ls="--"))
    labels.append("isotonic (recalibrated on validation)")
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.2, 1, 0.95 if title else 1))  # the legend below the x labels
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_intent_reliability(tables: dict, path, title: str | None = None):
    """Observed frequency against predicted probability of each manoeuvre (left, keep, right;
    one panel each), every model on each panel, points sized by their forecasts; ``tables``:
    model -> the ``reliability`` of :func:`arnp_pyro.inference.intent_calibration.
    intent_calibration` (class -> rows of mean_probability, frequency, n), with its ``ece``."""
    plt = _plt()
    classes = ("left", "keep", "right")
    fig, axes = plt.subplots(1, 3, figsize=(11, 4.2), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, c in zip(axes, classes, strict=True):
        ax.plot([0, 1], [0, 1], "k:", lw=1)
        for i, (name, t) in enumerate(tables.items()):
            rows = t["reliability"].get(c, [])
            if not rows:
                continue
            x = [r["mean_probability"] for r in rows]
            y = [r["frequency"] for r in rows]
            n = np.asarray([r["n"] for r in rows], float)
            col = colours[i % len(colours)]
            ax.plot(x, y, color=col, lw=1.2, label=f"{name} (ECE {t['ece'][c]:.3f})")
            ax.scatter(x, y, s=8 + 60 * n / n.max(), color=col, alpha=0.7)
        what = "no marking crossed" if c == "keep" else f"the {c} marking crossed"
        ax.set_title(f"{c}: {what} within 3 s", fontsize=9)
        ax.set_xlabel("predicted probability")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("observed frequency")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_sharpness_calibration(points: dict, path, horizon="3"):
    """points: model -> (quantile calibration error, 90 % interval width)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, (qce, width) in points.items():
        ax.scatter(qce, width, s=40)
        ax.annotate(name, (qce, width), fontsize=8, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel(f"lateral quantile calibration error at {horizon} s (lower is better)")
    ax.set_ylabel(f"lateral 90% interval width at {horizon} s (m)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_curve(curves: dict, path, xlabel: str, ylabel: str, logx: bool = False):
    """curves: label -> (xs, ys). The y axis turns symmetric-logarithmic when the values span
    more than two decades (an NLL of hundreds beside ones of order one hides the rest)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, (xs, ys) in curves.items():
        ax.plot(xs, ys, marker="o", label=label)
    ys = np.abs([y for _, (_, v) in curves.items() for y in v if y is not None and np.isfinite(y)])
    if len(ys) and ys.max() > 100 * max(np.median(ys), 1e-9):
        ax.set_yscale("symlog", linthresh=1.0)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_curves_panel(panels: dict, path, xlabel: str, refs: dict | None = None):
    """One panel per metric, side by side: ``panels`` title -> {label: (xs, means, sds)}, sds
    drawn as error bars where given; a log x axis; ``refs`` title -> a dashed reference level
    (a nominal coverage)."""
    plt = _plt()
    n = len(panels)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.8 * rows), squeeze=False)
    ticks = sorted({x for curves in panels.values() for xs, _, _ in curves.values() for x in xs})
    for ax, (title, curves) in zip(axes.flat, panels.items(), strict=False):
        for label, (xs, ys, sds) in curves.items():
            ok = [i for i, y in enumerate(ys) if y is not None and np.isfinite(y)]
            if not ok:
                continue
            err = [sds[i] if sds[i] is not None else 0.0 for i in ok]
            ax.errorbar([xs[i] for i in ok], [ys[i] for i in ok], yerr=err, marker="o",
                        capsize=3, label=label)  # fmt: skip
        if refs and title in refs:
            ax.axhline(refs[title], color="grey", ls="--", lw=1, label="nominal")
        ax.set_xscale("log")
        ax.set_xticks(ticks, [f"{x:g}" for x in ticks])  # every size named, not only 10^k
        ax.minorticks_off()
        ax.set_xlabel(xlabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=8,
               frameon=False)  # fmt: skip
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_fan_chart(history, truth, mean, std, path, title=""):
    """One forecast in the road plane: history [Nc, 2], truth/mean/std [Nt, 2] (lat, lon)."""
    plt = _plt()
    history, truth, mean, std = (np.asarray(a) for a in (history, truth, mean, std))
    fig, ax = plt.subplots(figsize=(4, 6))
    ax.plot(history[:, 0], history[:, 1], color="tab:orange", lw=3, label="observed")
    ax.plot(truth[:, 0], truth[:, 1], color="tab:orange", lw=1, label="ground truth")
    ax.plot(mean[:, 0], mean[:, 1], color="k", lw=1.5, label="predictive mean")
    for k in (1, 2):
        ax.fill_betweenx(
            mean[:, 1],
            mean[:, 0] - k * std[:, 0],
            mean[:, 0] + k * std[:, 0],
            color="tab:blue",
            alpha=0.25 / k,
            lw=0,
            label=f"±{k} sd (lateral)",
        )
    ax.set_xlabel("lateral offset from t0 (m)")
    ax.set_ylabel("longitudinal offset from t0 (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fixed_grid(
    plt, nrows: int, ncols: int, panel: tuple, sides: tuple, entries: int, entry_in: float, title,
    sharey="row", gap_h: float | None = None, legend_title: bool = False,
):  # fmt: skip
    """A figure of ``nrows`` x ``ncols`` panels sharing x (and y by ``sharey``), laid out in
    inches up front (no tight_layout measuring every panel's texts): ``panel`` (width, height,
    gap; ``gap_h`` between rows where it differs), ``sides`` (left for the y labels and ticks,
    right); on top the column titles (and the title), below the x ticks and label and then a
    legend of ``entries`` (under a title with ``legend_title``) in as many columns as the width
    holds at ``entry_in`` inches an entry. Returns the figure, the axes and the legend's
    columns."""
    (pw, ph, gap), (left, right) = panel, sides
    gap_h = gap if gap_h is None else gap_h
    W = left + right + ncols * pw + (ncols - 1) * gap
    ncol = max(1, min(entries, int(W / entry_in)))
    top = 0.8 if title else 0.35
    bottom = 0.65 + 0.2 * (-(-entries // ncol) + legend_title)
    H = top + bottom + nrows * ph + (nrows - 1) * gap_h
    fig, axes = plt.subplots(nrows, ncols, figsize=(W, H), sharex=True, sharey=sharey,
                             squeeze=False)  # fmt: skip
    fig.subplots_adjust(left=left / W, right=1 - right / W, bottom=bottom / H, top=1 - top / H,
                        wspace=gap / pw, hspace=gap_h / ph)  # fmt: skip
    return fig, axes, ncol


@_figure
def plot_fan_charts(grid: dict, path, levels=(0.9, 0.5), title: str | None = None):
    """Lateral offset against time, ``grid``: row label -> model -> series (``t_hist``, ``hist``,
    ``t``, ``truth``, ``median``, ``bands``: level -> (lo, hi)); one row per forecast, one column
    per model (the order first given), the same axes on a row."""
    plt = _plt()
    rows = list(grid)
    models = list(dict.fromkeys(m for r in grid.values() for m in r))
    # panels 2.3 x 2.0 in with 0.2 in between, the row labels (two lines) left of them; legend
    # entries of about 1.3 in: the bands, observed, ground truth, predictive median
    fig, axes, ncol = _fixed_grid(plt, len(rows), len(models), (2.3, 2.0, 0.2), (0.85, 0.15),
                                  len(levels) + 3, 1.3, title)  # fmt: skip
    for r, label in enumerate(rows):
        for c, m in enumerate(models):
            ax = axes[r][c]
            s = grid[label].get(m)
            if s is None:
                ax.axis("off")
                continue
            for k, level in enumerate(levels):
                lo, hi = s["bands"][level]
                ax.fill_between(s["t"], lo, hi, color="tab:blue", alpha=0.18 + 0.17 * k, lw=0,
                                label=f"{int(round(level * 100))}% interval")  # fmt: skip
            ax.plot(s["t_hist"], s["hist"], color="tab:orange", lw=2.5, label="observed")
            ax.plot(s["t"], s["truth"], color="tab:orange", lw=1, label="ground truth")
            ax.plot(s["t"], s["median"], color="k", lw=1.2, label="predictive median")
            ax.axvline(0, color="grey", lw=0.6, ls=":")
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(m, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{label}\nlateral offset (m)", fontsize=7)
            if r == len(rows) - 1:
                ax.set_xlabel("time from t0 (s)", fontsize=8)
            ax.tick_params(labelsize=7)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120)  # fixed margins: no tight_layout measuring 45 panels' texts
    plt.close(fig)


@_figure
def plot_error_by_phase(rows: dict, path, title: str | None = None):
    """Metrics against horizon, ``rows``: y label -> group -> model -> {horizon: value}; one row
    per metric, one column per group ("all" first, then the phases), every model on each panel
    (one colour per model throughout)."""
    plt = _plt()
    order = ["all", "crossing", "before", "after", "keep"]
    groups = [g for g in order if any(g in v for v in rows.values())]
    models = list(dict.fromkeys(m for v in rows.values() for d in v.values() for m in d))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {m: colours[i % len(colours)] for i, m in enumerate(models)}
    # panels 2.6 x 2.2 in with 0.25 in between; legend entries (model names) of about 1.1 in
    fig, axes, ncol = _fixed_grid(plt, len(rows), len(groups), (2.6, 2.2, 0.25), (0.8, 0.15),
                                  len(models), 1.1, title)  # fmt: skip
    for r, (ylabel, by_group) in enumerate(rows.items()):
        for c, g in enumerate(groups):
            ax = axes[r][c]
            for m, vals in by_group.get(g, {}).items():
                hs = sorted(vals)
                ax.plot(hs, [vals[h] for h in hs], marker="o", ms=3, color=colour[m], label=m)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(g, fontsize=9)
            if c == 0:
                ax.set_ylabel(ylabel, fontsize=8)
            if r == len(rows) - 1:
                ax.set_xlabel("horizon (s)", fontsize=8)
            ax.tick_params(labelsize=7)
    handles = [plt.Line2D([], [], color=colour[m], marker="o", ms=3) for m in models]
    fig.legend(handles, models, loc="lower center", ncol=ncol, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120)  # fixed margins: no tight_layout measuring every panel's texts
    plt.close(fig)


def lane_change_scene(tasks, pair, prediction=None, index: int = 0) -> dict:
    """The arrays of :func:`plot_lane_change_3d` for one forecast ``pair`` of a TaskSet.

    Positions are relative to the ego at t0 (lateral positive to the right, longitudinal
    forward), times relative to t0. The neighbours are the vehicles filling the slots at t0
    (the side grid for ``causal``, the lane-change roles for ``paper``), drawn over the
    history and the horizon (what they did after t0 is shown, never given to a model under
    ``causal``). ``prediction`` (a :class:`~arnp_pyro.inference.Prediction` of a batch whose
    ``index``-th task is ``pair``) adds the predictive mean and standard deviation.
    """
    from arnp_pyro.data.neighbours import SLOTS

    st = tasks.tensors
    m, k0 = pair
    c = tasks.config
    fr = np.arange(k0 - c.n_context + 1, k0 + c.n_target + 1)
    fr = fr[(fr >= 0) & (fr < int(st.length[m]))]
    t = st.t[m, fr] - st.t[m, k0]
    ego = st.ego[m, fr, :2] - st.ego[m, k0, :2]  # [T, 2] lateral, longitudinal
    past = t <= 1e-9
    slots = (st.causal_t if c.protocol != "paper" else st.paper_t)[m, k0].numpy()
    neighbours = {}
    for s, row in zip(SLOTS, slots, strict=True):
        if row >= st.n_agents:
            continue
        pres = st.present_t[row, fr].numpy()
        xy = st.agents_t[row, fr, :2].numpy() - st.ego[m, k0, :2]
        neighbours[s] = np.c_[xy[pres], t[pres]]  # [n, 3]
    sc = tasks.scenarios
    row = sc[sc["scenario_id"] == st.ids[m]].iloc[0]
    markers = []
    if int(row["n_lanes"]) > 0:
        x0 = float(row["lane_x0"]) - float(st.ego[m, k0, 0])
        markers = [x0 + k * float(row["lane_width"]) for k in range(int(row["n_lanes"]) + 1)]
    scene = {"t": t, "ego": ego, "past": past, "neighbours": neighbours, "lane_markers": markers,
             "kind": st.kind[m], "scenario": st.ids[m]}  # fmt: skip
    if prediction is not None:
        mask = prediction.mask[index].cpu().numpy()
        scene["mean"] = prediction.mean[index].cpu().numpy()[mask]
        scene["std"] = prediction.std[index].cpu().numpy()[mask]
        scene["t_pred"] = t[~past][: int(mask.sum())]
    return scene


@_figure
def plot_lane_change_3d(scenes: list[dict], path, titles=None):
    """The paper's Fig. 5: one lane change per panel in (lateral, longitudinal, time).

    Observed ego track thick, ground truth thin, predictive mean dashed with a surface of
    ± one standard deviation (lateral), the mean and the truth projected on the ground plane
    beside dashed lane markers, and the neighbours coloured by their slot at t0.
    """
    plt = _plt()
    fig = plt.figure(figsize=(6.2 * len(scenes), 5.6))
    colours = dict(zip(
        ("front", "following", "left_front", "left_alongside", "left_following", "right_front",
         "right_alongside", "right_following"),
        plt.rcParams["axes.prop_cycle"].by_key()["color"][2:] * 2, strict=False))  # fmt: skip
    for i, sc in enumerate(scenes):
        ax = fig.add_subplot(1, len(scenes), i + 1, projection="3d")
        t, ego, past = sc["t"], sc["ego"], sc["past"]
        floor = float(t.min())
        lon_lo, lon_hi = float(ego[:, 1].min()) - 10, float(ego[:, 1].max()) + 10
        lat_lo, lat_hi = float(ego[:, 0].min()) - 6, float(ego[:, 0].max()) + 6  # the ego's lanes
        for x in (x for x in sc["lane_markers"] if lat_lo <= x <= lat_hi):
            ax.plot([x, x], [lon_lo, lon_hi], [floor, floor], "k--", lw=0.6, alpha=0.6)
        ax.plot(ego[past, 0], ego[past, 1], t[past], color="tab:orange", lw=4, label="observed")
        ax.plot(ego[~past, 0], ego[~past, 1], t[~past], color="tab:orange", lw=1.2,
                label="ground truth")  # fmt: skip
        ax.plot(ego[~past, 0], ego[~past, 1], np.full((~past).sum(), floor), color="tab:orange",
                lw=0.8, alpha=0.6)  # fmt: skip
        if "mean" in sc:
            mu, sd, tp = sc["mean"], sc["std"], sc["t_pred"]
            ax.plot(mu[:, 0], mu[:, 1], tp, "k--", lw=1.5, label="predictive mean")
            ax.plot(mu[:, 0], mu[:, 1], np.full(len(tp), floor), "k:", lw=0.8)
            lat = np.stack([mu[:, 0] - sd[:, 0], mu[:, 0] + sd[:, 0]])  # [2, n]
            ax.plot_surface(lat, np.stack([mu[:, 1]] * 2), np.stack([tp] * 2), color="tab:blue",
                            alpha=0.3, linewidth=0)  # fmt: skip
            ax.plot([], [], color="tab:blue", alpha=0.4, lw=6, label="± 1 sd (lateral)")
        for slot, tr in sc["neighbours"].items():
            tr = tr[(tr[:, 0] >= lat_lo) & (tr[:, 0] <= lat_hi) & (tr[:, 1] >= lon_lo)
                    & (tr[:, 1] <= lon_hi)]  # fmt: skip
            if len(tr):
                ax.plot(tr[:, 0], tr[:, 1], tr[:, 2], color=colours.get(slot, "grey"), lw=1,
                        label=slot.replace("_", " "))  # fmt: skip
        ax.set_xlabel("lateral (m)")
        ax.set_ylabel("longitudinal (m)")
        ax.set_zlabel("time from t0 (s)")
        ax.set_xlim(lat_lo, lat_hi)
        ax.set_ylim(lon_lo, lon_hi)
        ax.set_title((titles or [None] * len(scenes))[i] or f"{sc['kind']}: {sc['scenario']}",
                     fontsize=9)  # fmt: skip
        ax.view_init(elev=22, azim=-60)
        ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_trajectory_overlay(groups: dict, path, title="lane changes, lateral offset"):
    """The paper's Fig. 4: many lateral trajectories against time, one panel per group
    (``label -> list of (t [T], lateral offset [T])``), aligned at the crossing (t = 0)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(groups), figsize=(4.6 * len(groups), 3.6), sharey=True,
                             squeeze=False)  # fmt: skip
    for ax, (label, tracks) in zip(axes[0], groups.items(), strict=True):
        for t, x in tracks:
            ax.plot(t, x, lw=0.5, alpha=0.35, color="tab:blue")
        ax.axvline(0, color="k", lw=0.6, ls=":")
        ax.set_title(f"{label} ({len(tracks)})", fontsize=9)
        ax.set_xlabel("time from the crossing (s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("lateral offset (m, right positive)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@_figure
def plot_intent(samples_by_outcome: dict, path, horizon_label="3 s ahead", title=None, ncols=4):
    """Predictive samples of the lateral offset at one horizon from forecasts at t0 = -2 s,
    split by the true outcome (``outcome -> {model: array of samples}``): one panel per model
    (in the order first given, ``ncols`` per row), one histogram per outcome."""
    plt = _plt()
    models = list(dict.fromkeys(m for d in samples_by_outcome.values() for m in d))
    ncols = max(1, min(ncols, len(models)))
    nrows = -(-len(models) // ncols)
    # panels 3.0 x 2.2 in, 0.2 in apart and 0.35 in between rows for each panel's title; each
    # column's x ticks and label under its lowest panel (where the last row is short, above
    # its empty places); the three outcomes' legend, with its title, at the bottom
    fig, axes, _ = _fixed_grid(plt, nrows, ncols, (3.0, 2.2, 0.2), (0.75, 0.15), 3, 1.0, title,
                               sharey=True, gap_h=0.35, legend_title=True)  # fmt: skip
    colour = {"left": "tab:red", "right": "tab:green", "keep": "tab:grey"}
    for ax, m in zip(axes.flat, models, strict=False):
        for outcome in ("left", "keep", "right"):
            d = samples_by_outcome.get(outcome, {})
            if m in d and len(d[m]):
                ax.hist(np.asarray(d[m]), bins=40, range=(-5, 5), density=True, alpha=0.45,
                        color=colour[outcome], label=outcome, histtype="stepfilled")  # fmt: skip
        ax.set_title(m, fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(models) :]:
        ax.axis("off")
    for c in range(ncols):  # the x axis under the lowest panel of each column
        r = max(r for r in range(nrows) if r * ncols + c < len(models) or r == 0)
        axes[r][c].tick_params(labelbottom=True)
        axes[r][c].set_xlabel(f"lateral offset {horizon_label} (m)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("predictive density", fontsize=8)
    handles = {}  # every outcome drawn in some panel, once
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    order = [o for o in ("left", "keep", "right") if o in handles]
    fig.legend([handles[o] for o in order], order, loc="lower center", ncol=3, fontsize=7,
               title="true outcome", title_fontsize=7)  # fmt: skip
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120)  # fixed margins: no tight_layout
    plt.close(fig)
