"""Calibration diagnostics with ArviZ: the one module of the project that imports ArviZ.

Uses the DataTree API of ArviZ 1.x through ``arviz-base`` / ``arviz-stats`` / ``arviz-plots``
(>= 0.8): a version change touches this file alone.

Predictions become a DataTree with groups ``posterior_predictive`` (chain 1, draw = the S
predictive samples) and ``observed_data``; each (axis, horizon) pair is one variable named like
``lateral_3s`` with the dimension ``task`` (one forecast: a scenario at one t0).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "to_datatree",
    "forecast_datatree",
    "plot_pit_ecdf",
    "pit_envelope_exceedance",
    "interval_summary",
    "arviz_versions",
]


def arviz_versions() -> dict:
    import arviz_base
    import arviz_plots
    import arviz_stats

    return {
        "arviz-base": arviz_base.__version__,
        "arviz-stats": arviz_stats.__version__,
        "arviz-plots": arviz_plots.__version__,
    }


def to_datatree(samples, y, mask, lead, horizons=(1.0, 2.0, 3.0, 4.0), scenario=None):
    """DataTree of predictive samples [S, B, Nt, d] and observations [B, Nt, d] per horizon.

    Tasks whose target at a horizon is padded are left out of that horizon's variable, so the
    variables may have different ``task`` lengths (named ``task_<h>s``).
    """
    import arviz_base as azb

    from .metrics import AXES, horizon_index

    samples = np.asarray(samples)
    y = np.asarray(y)
    mask = np.asarray(mask)
    pp, obs, dims, coords = {}, {}, {}, {}
    # axis-major: a plot of every variable shows the lateral panels first, then the longitudinal
    for a, axis in enumerate(AXES):
        for h in horizons:
            j = horizon_index(lead, h)
            if j is None:
                continue
            m = mask[:, j]
            if not m.any():
                continue
            tdim = f"task_{h:g}s"
            name = f"{axis}_{h:g}s"
            pp[name] = samples[None, :, m, j, a]  # [chain=1, draw=S, task]
            obs[name] = y[m, j, a]
            dims[name] = [tdim]
            if scenario is not None:
                coords[tdim] = [f"{scenario[i]}" for i in np.flatnonzero(m)]
    return azb.from_dict(
        {"posterior_predictive": pp, "observed_data": obs}, dims=dims, coords=coords or None
    )


def forecast_datatree(f, attrs: dict | None = None):
    """A DataTree of every forecast of ``f`` (:class:`~arnp_pyro.inference.evaluate.Forecasts`):
    ``posterior_predictive`` and ``observed_data`` hold ``lateral`` and ``longitudinal`` in metres
    with dimensions (chain, draw,) ``forecast``, ``lead``; ``forecast`` has the coordinates
    ``scenario`` and ``t0`` (s), ``lead`` is the target time in seconds after t0. Target times
    past a scenario's end are NaN (and ``observed_data.valid`` is False there)."""
    import arviz_base as azb

    from .metrics import AXES

    mask = np.asarray(f.mask)  # [B, Nt]
    samples = np.where(mask[None, ..., None], np.asarray(f.samples, dtype=float), np.nan)
    y = np.where(mask[..., None], np.asarray(f.y, dtype=float), np.nan)
    lead = np.asarray(f.lead, dtype=float)[0]  # the same for every task
    dims = ["forecast", "lead"]
    pp = {a: samples[None, ..., k] for k, a in enumerate(AXES)}  # [1, S, B, Nt]
    obs = {a: y[..., k] for k, a in enumerate(AXES)}  # [B, Nt]
    obs["valid"] = mask
    B = mask.shape[0]
    coords = {"forecast": np.arange(B), "lead": np.round(lead, 6)}
    dt = azb.from_dict(
        {"posterior_predictive": pp, "observed_data": obs},
        dims={k: dims for k in obs},
        coords=coords,
    )
    extra = {"scenario": ("forecast", np.asarray([str(s) for s in f.scenario]))}
    if f.t0 is not None:
        extra["t0"] = ("forecast", np.asarray(f.t0, dtype=float))
    for group in ("posterior_predictive", "observed_data"):
        dt[group] = dt[group].to_dataset().assign_coords(extra)
    dt.attrs.update(attrs or {})
    return dt


def pit_ecdf_plot(dt, title: str | None = None, ci_prob: float = 0.99, n_simulations: int = 1000):
    """ArviZ's PIT Δ-ECDF plot with its simultaneous envelope (simulated ``n_simulations``
    times), one panel per variable, laid out; its ``PlotCollection``."""
    import matplotlib

    matplotlib.use("Agg")
    import arviz_plots as azp

    from arnp_pyro.plotting import FIXED_TITLES

    with matplotlib.rc_context(FIXED_TITLES):  # titles at a fixed height: a quarter faster
        pc = azp.plot_ppc_pit(
            dt,
            ci_prob=ci_prob,
            backend="matplotlib",
            stats={"ecdf_pit": {"n_simulations": n_simulations}},
        )
    fig = pc.viz["figure"].item() if hasattr(pc.viz, "__getitem__") else None
    if fig is not None:
        _layout_panel_grid(fig, len(dt.posterior_predictive.data_vars), title)
    return pc


def plot_pit_ecdf(
    dt, path, title: str | None = None, ci_prob: float = 0.99, n_simulations: int = 1000
) -> None:
    """:func:`pit_ecdf_plot` saved to ``path``."""
    import matplotlib.pyplot as plt

    pit_ecdf_plot(dt, title, ci_prob, n_simulations).savefig(path)
    plt.close("all")


def _layout_panel_grid(fig, n: int, title: str | None) -> None:
    """Room for every panel's title and labels, none overlapping another, on a grid of ``n``
    panels (up to 4 a row): margins and gaps fixed in inches, without ``tight_layout``'s
    measuring of every text (a third of a PIT figure's time)."""
    cols = min(n, 4)
    rows = -(-n // cols)
    W, H = 4.2 * cols, 3.2 * rows + 0.6
    fig.set_size_inches(W, H)
    for ax in fig.axes[: n - cols]:  # the bottom row alone keeps the "PIT" label
        ax.set_xlabel("")
    if title:
        fig.suptitle(title)
    left, right, bottom, top = 1.0, 0.15, 0.6, 0.75 if title else 0.4
    gap_w, gap_h = 1.05, 0.55
    aw = (W - left - right - (cols - 1) * gap_w) / cols
    ah = (H - bottom - top - (rows - 1) * gap_h) / rows
    fig.subplots_adjust(
        left=left / W, right=1 - right / W, bottom=bottom / H, top=1 - top / H,
        wspace=gap_w / aw, hspace=gap_h / ah,
    )  # fmt: skip


def pit_envelope_exceedance(dt, ci_prob: float = 0.99, n_simulations: int = 1000) -> dict:
    """Per variable, the fraction of PIT Δ-ECDF points outside ArviZ's simultaneous envelope:
    the numbers :func:`plot_pit_ecdf` draws (0 for a calibrated model, up to ``1 - ci_prob`` of
    calibrated data sets leave it somewhere by chance)."""
    from arviz_stats.ecdf_utils import difference_ecdf_pit

    pp = dt.posterior_predictive.to_dataset()
    obs = dt.observed_data.to_dataset()
    d = difference_ecdf_pit(pp, obs, ci_prob, False, n_simulations)
    out = {}
    for v in d.data_vars:
        y, lo, hi = (d[v].sel(plot_axis=k).values for k in ("y", "y_bottom", "y_top"))
        out[v] = float(np.mean((y < lo - 1e-9) | (y > hi + 1e-9)))
    return out


def interval_summary(dt, prob: float = 0.9) -> dict:
    """Mean width of ArviZ's equal-tailed and highest-density intervals per variable."""
    import arviz_stats as azs

    pp = dt.posterior_predictive.to_dataset()
    eti = azs.eti(pp, prob=prob)
    hdi = azs.hdi(pp, prob=prob)
    out = {}
    for v in pp.data_vars:
        e = eti[v].values
        h = hdi[v].values
        out[v] = {
            "eti_width": float(np.mean(e[..., 1] - e[..., 0])),
            "hdi_width": float(np.mean(h[..., 1] - h[..., 0])),
        }
    return out
