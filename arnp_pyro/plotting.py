"""Figures: error against horizon, reliability, sharpness against calibration, learning curves,
and fan charts of single forecasts (the paper's Fig. 4/5 in the plane)."""

from __future__ import annotations

import numpy as np

__all__ = [
    "plot_error_vs_horizon",
    "plot_reliability",
    "plot_reliability_diagram",
    "plot_sharpness_calibration",
    "plot_curve",
    "plot_fan_chart",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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


def plot_reliability_diagram(curves: dict, levels, path, title: str | None = None):
    """Observed against nominal central-interval coverage, one panel per horizon, every model on
    each panel with the ideal line; ``curves``: model -> {"raw": {h: [observed per level]},
    "isotonic": {h: [...]}} (the recalibrated curve dashed beside the raw one)."""
    plt = _plt()
    hs = sorted({h for c in curves.values() for h in c.get("raw", {})}, key=float)
    if not hs:
        return
    fig, axes = plt.subplots(1, len(hs), figsize=(3.4 * len(hs), 3.9), sharey=True, squeeze=False)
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
    fig.tight_layout(rect=(0, 0.12, 1, 0.95 if title else 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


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


def plot_curve(curves: dict, path, xlabel: str, ylabel: str, logx: bool = False):
    """curves: label -> (xs, ys)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, (xs, ys) in curves.items():
        ax.plot(xs, ys, marker="o", label=label)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
