"""Calibration diagnostics with ArviZ: the one module of the project that imports ArviZ.

Uses the DataTree API of ArviZ 1.x through ``arviz-base`` / ``arviz-stats`` / ``arviz-plots``
(>= 0.8): a version change touches this file alone.

Predictions become a DataTree with groups ``posterior_predictive`` (chain 1, draw = the S
predictive samples) and ``observed_data``; each (axis, horizon) pair is one variable named like
``lateral_3s`` with the dimension ``task`` (one forecast: a scenario at one t0).
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_datatree", "plot_pit_ecdf", "interval_summary", "arviz_versions"]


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
    for h in horizons:
        j = horizon_index(lead, h)
        if j is None:
            continue
        m = mask[:, j]
        if not m.any():
            continue
        tdim = f"task_{h:g}s"
        for a, axis in enumerate(AXES):
            name = f"{axis}_{h:g}s"
            pp[name] = samples[None, :, m, j, a]  # [chain=1, draw=S, task]
            obs[name] = y[m, j, a]
            dims[name] = [tdim]
        if scenario is not None:
            coords[tdim] = [f"{scenario[i]}" for i in np.flatnonzero(m)]
    return azb.from_dict(
        {"posterior_predictive": pp, "observed_data": obs}, dims=dims, coords=coords or None
    )


def plot_pit_ecdf(dt, path, title: str | None = None, ci_prob: float = 0.99) -> None:
    """ArviZ's PIT Δ-ECDF plot with its simultaneous envelope, one panel per variable."""
    import matplotlib

    matplotlib.use("Agg")
    import arviz_plots as azp
    import matplotlib.pyplot as plt

    pc = azp.plot_ppc_pit(dt, ci_prob=ci_prob, backend="matplotlib")
    fig = pc.viz["figure"].item() if hasattr(pc.viz, "__getitem__") else None
    if fig is not None and title:
        fig.suptitle(title)
    pc.savefig(path)
    plt.close("all")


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
