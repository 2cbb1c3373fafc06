"""Figure data: the fan charts' bands are the predictive mixture's central intervals, the forecasts
they show are chosen per outcome, and error-by-phase curves keep every phase and drop holes."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal

from arnp_pyro.data.tasks import Batch
from arnp_pyro.inference.evaluate import Forecasts
from arnp_pyro.inference.figures import fan_indices, fan_series, phase_curves

GROUP_ORDER = ("all", "crossing", "before", "after", "keep")  # plot_error_by_phase columns


def _forecasts(loc, scale, kinds, t0s, scenarios, mask=None):
    S, B, Nt, _ = loc.shape
    lead = (torch.arange(1, Nt + 1) * 0.5).expand(B, Nt)  # 0.5 s spacing
    mask = torch.ones(B, Nt, dtype=torch.bool) if mask is None else mask
    return Forecasts(loc, scale, loc.clone(), torch.zeros(B, Nt, 2), mask, lead, scenarios,
                     torch.tensor(t0s), ["crossing"] * B, list(kinds))  # fmt: skip


def _batch(Nc=5, Nt=8):
    yc = torch.arange(Nc, dtype=torch.float)[None, :, None].expand(1, Nc, 2).clone()  # [1, Nc, 2]
    mask_c = torch.ones(1, Nc, dtype=torch.bool)
    mask_c[0, 0] = False  # the oldest context point is padding
    return Batch(
        xc=torch.zeros(1, Nc, 2, 3), yc=yc, xt=torch.zeros(1, Nt, 2, 3), yt=None, mask_c=mask_c,
        mask_t=torch.ones(1, Nt, dtype=torch.bool), t0=torch.zeros(1),
        lead=(torch.arange(1, Nt + 1) * 0.5)[None], scenario=["s"],
    )  # fmt: skip


def test_fan_bands_are_the_mixture_central_intervals():
    Nt = 8
    # two equal components at -2 and +2 (sd 0.5) on the lateral axis of forecast 1
    loc = torch.zeros(2, 2, Nt, 2)
    loc[0, 1, :, 0], loc[1, 1, :, 0] = -2.0, 2.0
    scale = torch.full((2, 2, Nt, 2), 0.5)
    mask = torch.ones(2, Nt, dtype=torch.bool)
    mask[1, -2:] = False  # the last two targets of forecast 1 unobserved
    f = _forecasts(loc, scale, ["keep", "left"], [0.0, 0.0], ["a", "b"], mask)
    s = fan_series(f, _batch(Nt=Nt), 1, n=20000, seed=0)
    assert s["t"].tolist() == pytest.approx([0.5 * k for k in range(1, 7)])
    # history: the masked oldest point dropped, times spaced like the targets, ending at t0
    assert s["t_hist"].tolist() == pytest.approx([-1.5, -1.0, -0.5, 0.0])
    assert s["hist"].tolist() == [1.0, 2.0, 3.0, 4.0]

    def cdf(x):
        return float(
            (Normal(-2.0, 0.5).cdf(torch.tensor(x)) + Normal(2.0, 0.5).cdf(torch.tensor(x))) / 2
        )

    for level, (lo, hi) in s["bands"].items():
        assert lo.shape == (6,)
        # the mixture's own quantiles: mass (1 - level) / 2 below lo, as much above hi
        assert cdf(float(lo.mean())) == pytest.approx((1 - level) / 2, abs=0.01)
        assert 1 - cdf(float(hi.mean())) == pytest.approx((1 - level) / 2, abs=0.01)
    lo50, hi50 = s["bands"][0.5]
    assert abs(float(lo50.mean()) + 2.0) < 0.5 and abs(float(hi50.mean()) - 2.0) < 0.5  # bimodal
    assert abs(float(s["median"].mean())) < 0.3


def test_fan_indices_choose_one_full_forecast_per_outcome_nearest_t0():
    B, Nt = 6, 4
    loc, scale = torch.zeros(2, B, Nt, 2), torch.ones(2, B, Nt, 2)
    mask = torch.ones(B, Nt, dtype=torch.bool)
    mask[1, -1] = False  # the left forecast at -2 s is cut short: not shown
    kinds = ["left", "left", "left", "keep", "right", "left"]
    t0s = [-3.0, -2.0, -1.0, 0.5, -2.2, -2.0]
    scen = ["L1", "L1", "L1", "K1", "R1", "L2"]
    idx = fan_indices(_forecasts(loc, scale, kinds, t0s, scen, mask), t0=-2.0)
    assert list(idx.values()) == [0, 4, 3]  # left (L1, nearest full), right, keep; L2 not used
    assert list(idx)[0].startswith("left, L1") and "t0 = -3.0 s" in list(idx)[0]


def test_phase_curves_keep_phases_and_drop_missing_values():
    per_h = {1.0: {"lateral_rmse": 0.1}, 2.0: {"lateral_rmse": math.nan}}
    results = {
        "m": {
            "per_horizon": per_h,
            "per_phase": {
                "crossing": {"per_horizon": {1.0: {"lateral_rmse": 0.3}}},
                "crossing_left": {"per_horizon": {1.0: {"lateral_rmse": 0.4}}},
                "keep": {"per_horizon": {1.0: {"other": 1.0}}},
            },
        }
    }
    c = phase_curves(results, "lateral_rmse")
    assert c == {"all": {"m": {1.0: 0.1}}, "crossing": {"m": {1.0: 0.3}}}


@pytest.mark.parametrize("shape", [(1, 1), (5, 9)])
def test_fan_chart_panels_labels_title_and_legend_do_not_overlap(tmp_path, monkeypatch, shape):
    """The fan charts' fixed margins leave room for the row labels (two lines), the widest
    tick labels the data give (-40), the column titles, the title and the legend: no panel's
    drawn extent meets another's, the title's or the legend's, and all lie inside the figure."""
    import numpy as np

    from arnp_pyro.plotting import plot_fan_charts

    seen = _layout_spy(monkeypatch)
    t, th = np.linspace(0.1, 4, 40), np.linspace(-3, 0, 30)
    rows, cols = shape

    def series(k):
        bands = {0.9: (-t / 2 - 10 * k, t / 2), 0.5: (-t / 4, t / 4)}
        return {"t_hist": th, "hist": 0 * th - k, "t": t, "truth": t / 10 - 3.5 * k,
                "median": t / 20, "bands": bands}  # fmt: skip

    grid = {f"t0 = -{r} s\n(crossing)": {f"model{c}": series(r * 4) for c in range(cols)}
            for r in range(rows)}  # fmt: skip
    plot_fan_charts(grid, tmp_path / "f.png", title="causal: lateral forecasts, 90 % and 50 %")
    _assert_apart(seen, rows * cols)


def _layout_spy(monkeypatch) -> dict:
    """What the next savefig draws: each panel's drawn extent, the title's and the legend's,
    and the figure's box."""
    import matplotlib.figure

    seen = {}
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *a, **k):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        seen["panels"] = [ax.get_tightbbox(r) for ax in fig.axes if ax.axison]
        seen["others"] = [fig._suptitle.get_window_extent(r), fig.legends[0].get_window_extent(r)]
        seen["figure"] = fig.bbox
        return save(fig, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return seen


def _assert_apart(seen: dict, n_panels: int) -> None:
    """Every panel, the title and the legend inside the figure; no two of them meet."""
    fg, panels = seen["figure"], seen["panels"]
    assert len(panels) == n_panels
    for a in panels + seen["others"]:
        assert fg.x0 <= a.x0 and a.x1 <= fg.x1 and fg.y0 <= a.y0 and a.y1 <= fg.y1, (a, fg)
    for i, a in enumerate(panels):
        assert not any(a.overlaps(o) for o in seen["others"]), a
        for b in panels[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    assert not seen["others"][0].overlaps(seen["others"][1])


@pytest.mark.parametrize(
    ("groups", "n_models"), [(("all",), 9), (GROUP_ORDER, 9), (GROUP_ORDER, 1)]
)
def test_error_by_phase_panels_labels_title_and_legend_do_not_overlap(
    tmp_path, monkeypatch, groups, n_models
):
    """plot_error_by_phase's fixed margins (no tight_layout) leave room for the y labels, the
    widest tick labels (-12.5), the column titles, the title and a legend of up to nine models
    in as many rows as it needs."""
    from arnp_pyro.plotting import plot_error_by_phase

    seen = _layout_spy(monkeypatch)
    hs = [0.5 * i for i in range(1, 9)]
    models = [f"model{i}" for i in range(n_models)]
    metrics = (("lateral RMSE (m)", 0.0), ("lateral NLL (nats)", -12.5))
    rows = {label: {g: {m: {h: lo + (i + 1) * h for h in hs} for i, m in enumerate(models)}
                    for g in groups} for label, lo in metrics}  # fmt: skip
    plot_error_by_phase(rows, tmp_path / "e.png", title="lateral error by phase (causal)")
    _assert_apart(seen, 2 * len(groups))


@pytest.mark.parametrize("n_models", [1, 3])
def test_fan_chart_legend_fits_inside_the_figure(tmp_path, monkeypatch, n_models):
    """The legend's entries, in as many columns as the width holds, lie inside the figure
    (they were cut at both edges: "predictive media")."""
    import matplotlib.figure
    import numpy as np

    from arnp_pyro.plotting import plot_fan_charts

    seen = {}
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *a, **k):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        seen["legend"] = fig.legends[0].get_window_extent(r)
        seen["figure"] = fig.bbox
        return save(fig, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    t, th = np.linspace(0.1, 4, 40), np.linspace(-3, 0, 30)
    s = {"t_hist": th, "hist": 0 * th, "t": t, "truth": t / 10, "median": t / 20,
         "bands": {0.9: (-t / 2, t / 2), 0.5: (-t / 4, t / 4)}}  # fmt: skip
    plot_fan_charts({"t0 = -1 s": {f"m{i}": s for i in range(n_models)}}, tmp_path / "f.png")
    lg, fg = seen["legend"], seen["figure"]
    assert fg.x0 <= lg.x0 and lg.x1 <= fg.x1 and fg.y0 <= lg.y0, (lg, fg)


@pytest.mark.parametrize(("n_models", "ncols"), [(1, 4), (4, 4), (9, 4), (9, 3)])
def test_intent_panels_labels_title_and_legend_do_not_overlap(
    tmp_path, monkeypatch, n_models, ncols
):
    """plot_intent's fixed margins (no tight_layout) leave room for the y labels, each column's
    x ticks and label under its lowest panel (also where the last row is short), the panel
    titles, the title and the legend of the outcomes."""
    import numpy as np

    from arnp_pyro.plotting import plot_intent

    seen = _layout_spy(monkeypatch)
    rng = np.random.default_rng(0)
    d = {o: {f"model{i}": rng.normal(size=200) for i in range(n_models)}
         for o in ("left", "keep", "right")}  # fmt: skip
    title = "predictive samples 3 s ahead from t0 = -2 s (causal)"
    plot_intent(d, tmp_path / "i.png", title=title, ncols=ncols)
    _assert_apart(seen, n_models)
