"""A trained run as one object that forecasts: the notebook user's route (issue 34).

    import arnp_pyro
    forecast = arnp_pyro.load_run("runs/arnp")
    dt = forecast.predict(split="test", calibration="conformal")  # an ArviZ DataTree

``predict`` reads the data the run was trained on (its ``config.json``) unless it is given,
with the run's own split, and returns predictive draws in metres as a DataTree whose
dimensions are ``forecast`` (one per scenario and forecast time, with ``scenario`` and ``t0``
as coordinates) and ``lead`` (seconds ahead of t0, the target time). ``calibration`` fits a
recalibration on the validation split's forecasts and applies it:

* ``"scaled"``: the spread around the mean scaled per target time and axis to minimise the
  validation NLL (:func:`~arnp_pyro.inference.recalibration.fit_variance_scaling`);
* ``"conformal"``: the split-conformal factor for central ``level`` intervals
  (:func:`~arnp_pyro.inference.recalibration.fit_coverage_scaling`);
* ``"isotonic"``: the isotonic map of the PIT values per target time and axis, its draws by the
  inverse of the recalibrated CDF (:func:`isotonic_draws`);
* ``"mondrian"``: a split-conformal factor per group of forecasts known at t0 (bins of the
  ego's lateral speed and of the predicted probability of a change,
  :class:`~arnp_pyro.inference.conditional.MondrianConformal`), so that each group's central
  ``level`` intervals hold, not only all of them together.

:meth:`Forecaster.predictive` is the same forecast as a plain ``pyro.infer.Predictive``: the
model with the conditional prior q(z | s_C) as its guide, normalisation and the targets'
removal inside, draws in metres at site ``"forecast"``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyro
import torch
from pyro import poutine

from .checkpoint import load_run as _load_run_parts
from .evaluate import Forecasts, collect, spread_scaled
from .metrics import mixture_icdf, pit_values
from .recalibration import IsotonicCalibrator, fit_coverage_scaling, fit_variance_scaling

__all__ = [
    "Forecaster",
    "load_run",
    "CALIBRATIONS",
    "fit_isotonic",
    "isotonic_draws",
    "simulated_scenarios",
]

#: the ``calibration=`` choices of :meth:`Forecaster.predict` (None: the model as trained)
CALIBRATIONS = (None, "scaled", "conformal", "isotonic", "mondrian")


def simulated_scenarios(run_config: dict) -> int:
    """How many scenarios a run trained on the built-in simulator simulated (0: it read data),
    under its name now or the one ``arnp train`` wrote before 2026-12-25."""
    return int(run_config.get("n_scenarios") or run_config.get("sim_scenarios") or 0)


def load_run(run_dir, which: str = "best", device=None) -> Forecaster:
    """The run in ``run_dir`` as a Forecaster (``best.pt``; ``which="last"``: its last
    checkpoint)."""
    model, task_config, run_config = _load_run_parts(run_dir, which, device)
    return Forecaster(model, task_config, run_config, Path(run_dir))


def fit_isotonic(v: Forecasts) -> IsotonicCalibrator:
    """The isotonic map of the PIT values of the forecasts ``v`` per target frame and axis
    (keys ``(j, a)``)."""
    iso = IsotonicCalibrator()
    pit = pit_values(v.loc, v.scale, v.y)  # [B, Nt, d]
    for j in range(pit.shape[1]):
        for a in range(pit.shape[2]):
            iso.fit((j, a), pit[v.mask[:, j], j, a].numpy())
    return iso


def isotonic_draws(f: Forecasts, iso: IsotonicCalibrator, seed: int = 0) -> Forecasts:
    """``f`` with its draws replaced by draws of the isotonically recalibrated predictive:
    per point, u ~ U(0, 1) is mapped through the inverse of the fitted map (key ``(j, a)``:
    target frame, axis) and then through the inverse CDF of the mixture
    (:func:`~.metrics.mixture_icdf`). The components are kept as they are (the recalibrated
    predictive is no Gaussian mixture)."""
    S, B, Nt, d = f.samples.shape
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(B, Nt, d, S, generator=gen, dtype=torch.float64)  # [B, Nt, d, S]
    for (j, a), (x, yv) in iso.maps.items():
        # the inverse of a non-decreasing map: interpolate with the axes swapped
        u[:, j, a] = torch.as_tensor(np.interp(u[:, j, a].numpy(), yv, x))
    draws = mixture_icdf(f.loc.double(), f.scale.double(), u)  # [B, Nt, d, S]
    draws = draws.permute(3, 0, 1, 2).to(f.samples.dtype)  # [S, B, Nt, d]
    return replace(f, samples=draws)


@dataclass
class Forecaster:
    """A trained model with its task settings and run record (:func:`load_run`)."""

    model: object
    task_config: object
    run_config: dict
    run_dir: Path

    # -- data ------------------------------------------------------------------------------
    def data(self, data=None, progress: bool = False):
        """``data`` (a path or a ScenarioSet), or the set the run was trained on (simulated
        again from its seed, with a progress bar if ``progress``), with the run's own
        train/val/test split where the set has none (by scenario, the run's seed)."""
        from arnp_pyro.data import load_or_simulate, split_where_missing

        seed = int(self.run_config.get("seed", 0))
        n_scenarios = simulated_scenarios(self.run_config)
        if data is None:
            data = self.run_config.get("data")
            if data is None and not n_scenarios:
                raise ValueError(f"{self.run_dir}: config.json records no data; pass data=")
        sset = load_or_simulate(data, n_scenarios, seed, progress=progress)
        return split_where_missing(sset, seed, needs=("train", "val"))

    def tasks(self, data=None, split: str = "test", progress: bool = False):
        """The forecast tasks of one split (``"all"``: every scenario) of :meth:`data`."""
        from arnp_pyro.data import TaskSet

        sset = self.data(data, progress)
        return TaskSet(sset if split == "all" else sset.split(split), self.task_config)

    # -- forecasts ---------------------------------------------------------------------------
    def forecasts(self, data=None, split: str = "test", num_samples: int = 64, seed: int = 0):
        """Every forecast of the split as :class:`~arnp_pyro.inference.evaluate.Forecasts`."""
        return collect(self.model, self.tasks(data, split), num_samples, seed)

    def calibrate(self, f: Forecasts, method, data=None, level: float = 0.9,
                  num_samples: int = 64, seed: int = 0,
                  split: str = "test") -> Forecasts:  # fmt: skip
        """``f`` (the forecasts of ``split``) recalibrated by ``method`` (:data:`CALIBRATIONS`),
        fitted on the validation split's forecasts of ``data``."""
        if method not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {CALIBRATIONS}, got {method!r}")
        if method is None:
            return f
        v = self.forecasts(data, "val", num_samples, seed)
        if method == "mondrian":
            from .conditional import MondrianConformal, t0_features

            fv = t0_features(self.tasks(data, "val"), v)
            cal = MondrianConformal.fit(v, fv, level)
            return cal.apply(f, t0_features(self.tasks(data, split), f))
        if method == "scaled":
            return spread_scaled(f, fit_variance_scaling(v.loc, v.scale, v.y, v.mask))
        if method == "conformal":
            factors = fit_coverage_scaling(v.loc, v.scale, v.y, v.mask, level)
            if not torch.isfinite(factors).all():
                raise ValueError(
                    f"calibration='conformal': too few validation forecasts for level {level} "
                    "at some target time (the (n + 1) quantile is beyond the n scores)"
                )
            return spread_scaled(f, factors)
        return isotonic_draws(f, fit_isotonic(v), seed)

    def predict(self, data=None, split: str = "test", calibration=None, level: float = 0.9,
                num_samples: int = 64, seed: int = 0):  # fmt: skip
        """Every forecast of ``split`` as an ArviZ DataTree (see the module docstring)."""
        from .diagnostics import forecast_datatree

        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {CALIBRATIONS}, got {calibration!r}")
        data = self.data(data)  # read (or simulated) once, for the test and validation splits
        f = self.forecasts(data, split, num_samples, seed)
        f = self.calibrate(f, calibration, data, level, num_samples, seed, split)
        attrs = {"model": self.model.name, "run": str(self.run_dir), "split": split,
                 "calibration": str(calibration), "level": level}  # fmt: skip
        return forecast_datatree(f, attrs)

    def predictive(self, num_samples: int = 64, return_sites=("forecast",)):
        """``pyro.infer.Predictive`` of the forecast: called on a raw batch (metres, as
        :meth:`arnp_pyro.data.TaskSet.batch` gives it; its targets are never read), it draws z
        from the conditional prior (the guide ``prior_guide``) and y_T from the model, and
        returns ``{"forecast": [S, B, Nt, d]}`` in metres, as :func:`~arnp_pyro.inference.predict`
        does."""
        m = self.model
        m.eval()

        def context_only(batch):
            return m.normalizer.transform(batch).without_targets()

        def model(batch):
            nb = context_only(batch)
            with pyro.get_param_store().scope(), poutine.trace() as tr:
                m.model(nb)
            y = tr.trace.nodes["y"]["value"]  # [..., B, Nt, d] normalised
            off = batch.frame_offsets()
            shift = 0.0 if off is None else off[1]
            B, Nt = nb.mask_t.shape
            # the plates of the model (dims -2, -1) under names of their own
            tasks, targets = pyro.plate("f_tasks", B, dim=-2), pyro.plate("f_targets", Nt, dim=-1)
            with tasks, targets:
                metres = y * m.normalizer.y_scale_t(nb.yc) + shift  # [..., B, Nt, d]
                pyro.deterministic("forecast", metres, event_dim=1)

        def guide(batch):
            with pyro.get_param_store().scope():
                m.prior_guide(context_only(batch))

        return pyro.infer.Predictive(
            model, guide=guide, num_samples=num_samples, return_sites=return_sites, parallel=True
        )
