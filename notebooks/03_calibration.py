# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Calibration: ARNP against the baselines, with ArviZ
#
# Every model is evaluated on the same held-out forecasts; the library returns ArviZ DataTrees
# (`to_datatree`) on which the PIT Δ-ECDF with its simultaneous envelope and the interval
# widths are computed. The PIT figures use 1000 draws from each forecast's predictive mixture
# (cheap: no model run), so that a calibrated model stays inside the envelope. Recalibration
# (variance scaling and isotonic, fitted on validation forecasts) is shown before and after, with
# the reliability diagram. `ARNP_NOTEBOOK_SMALL=1` (set by the tests) runs a small setting.

# %%
import os

import torch

from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit, mixture_draws
from arnp_pyro.inference.diagnostics import (
    interval_summary,
    pit_envelope_exceedance,
    plot_pit_ecdf,
    to_datatree,
)
from arnp_pyro.inference.evaluate import RELIABILITY_LEVELS, evaluate
from arnp_pyro.inference.intent import intent_samples, intent_summary
from arnp_pyro.models import build
from arnp_pyro.plotting import plot_intent, plot_reliability_diagram

torch.set_num_threads(int(os.environ.get("ARNP_THREADS", "2")))  # tests: one per worker
SMALL = os.environ.get("ARNP_NOTEBOOK_SMALL") == "1"
N_SCENARIOS, STEPS = (40, 150) if SMALL else (300, 2000)
MODELS = ("arnp", "rkhs", "blr", "cv") if SMALL else ("arnp", "anp", "rmin", "rkhs", "blr", "cv")

# %%
data = simulate(n_scenarios=N_SCENARIOS, seed=0).with_split(seed=0)
tasks = {s: TaskSet(data.split(s), TaskConfig(protocol="causal", eval_t0_step_s=1.0))
         for s in ("train", "val", "test")}
results = {}
for name in MODELS:
    m = build(name, seed=0)
    fit(m, tasks["train"], tasks["val"], FitConfig(steps=STEPS, val_every=50, seed=0),
        progress=False)
    results[name] = evaluate(m, tasks["test"], tasks["val"], num_samples=16, seed=0)

# %% [markdown]
# ## PIT Δ-ECDF (ArviZ) and interval widths on the DataTree of each model

# %%
exceed, widths = {}, {}
for name, r in results.items():
    f = r["_forecasts"]
    dt = to_datatree(mixture_draws(f.loc, f.scale, 1000), f.y, f.mask, f.lead, horizons=(1.0, 3.0))
    plot_pit_ecdf(dt, f"pit_{name}.png", title=f"{name}: PIT Δ-ECDF with 99% envelope")
    exceed[name] = pit_envelope_exceedance(dt)
    widths[name] = interval_summary(dt, 0.9)["lateral_3s"]
    print(name, "fraction outside the envelope:", {k: round(v, 3) for k, v in exceed[name].items()},
          "90% ETI / HDI width lateral 3 s:", {k: round(v, 2) for k, v in widths[name].items()})

# %% [markdown]
# ## Before and after recalibration (fitted on validation, measured on test), lateral, 3 s

# %%
rows = {}
for name, r in results.items():
    c = r["calibration"]
    rows[name] = {
        "cov90 raw": c["before"][3.0]["coverage_90_lateral"],
        "cov90 variance-scaled": c["variance_scaled"][3.0]["coverage_90_lateral"],
        "cov90 isotonic": c["isotonic"][3.0]["coverage_90_lateral"],
        "QCE raw": c["before"][3.0]["qce_lateral"],
        "QCE isotonic": c["isotonic"][3.0]["qce_lateral"],
    }
    print(name, {k: round(v, 3) for k, v in rows[name].items()})
curves = {
    n: {kind: {h: v["reliability_lateral"] for h, v in r["calibration"][key].items()}
        for kind, key in (("raw", "before"), ("isotonic", "isotonic"))}
    for n, r in results.items()
}
plot_reliability_diagram(curves, RELIABILITY_LEVELS, "reliability_diagram.png",
                         title="reliability, protocol causal")

# %% [markdown]
# ## Intent: predictive samples 3 s ahead from t0 = -2 s, split by the true outcome
#
# At t0 = -2 s (before the crossing of a change; the same instant of a lane-keeping window) a
# change to the left, a change to the right and lane keeping are all possible: does a model's
# predictive distribution put its mass on the side the vehicle then takes?
# `inference.intent.intent_summary` gives the exact mixture probability of the true outcome
# (left below -0.5 m, keep within 0.5 m, right above), averaged over the outcomes so that a
# model blind to intent scores one third.

# %%
intent, mass = {}, {}
for name, r in results.items():
    f = r["_forecasts"]
    mass[name] = intent_summary(f)
    for kind, draws in intent_samples(f, n=200).items():
        intent.setdefault(kind, {})[name] = draws
plot_intent(intent, "intent.png", title="predictive samples at t0 = -2 s, by true outcome")
print("forecasts:", next(iter(mass.values()))["n"], "mass on the true outcome:",
      {k: round(v["mass_correct"], 2) for k, v in mass.items()})

# %% [markdown]
# ## Checks

# %%
for name, r in rows.items():
    assert all(0.0 <= v <= 1.0 for v in r.values()), (name, r)
    assert widths[name]["hdi_width"] <= widths[name]["eti_width"] * 1.05  # HDI is the shortest
    assert all(0.0 <= v <= 1.0 for v in exceed[name].values())
mean_qce = {k: sum(r[k] for r in rows.values()) / len(rows) for k in ("QCE raw", "QCE isotonic")}
print(mean_qce)
assert mean_qce["QCE isotonic"] < mean_qce["QCE raw"] + 0.05
assert os.path.getsize("reliability_diagram.png") > 10_000
assert all(sum(v["n"].values()) > 0 and 0.0 <= v["mass_correct"] <= 1.0 for v in mass.values())
assert os.path.getsize("intent.png") > 5_000
