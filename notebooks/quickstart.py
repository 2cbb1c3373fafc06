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
# # arnp-pyro quickstart
#
# Simulate lane changes, train the ARNP (a Pyro model/guide pair) with `fit`'s default
# objective, the predictive objective (a `Trace_ELBO` subclass over the conditional-prior
# guide; eq. 5's `Trace_ELBO` is `FitConfig(objective="trace")`), predict with
# `pyro.infer.Predictive`, and check the forecast against constant velocity.
# `ARNP_NOTEBOOK_SMALL=1` (set by the tests) runs a small setting.

# %%
import os

import torch

from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit, log_likelihood, predict
from arnp_pyro.inference.metrics import horizon_metrics
from arnp_pyro.models import build
from arnp_pyro.plotting import plot_fan_chart

torch.set_num_threads(int(os.environ.get("ARNP_THREADS", "2")))  # tests: one per worker
SMALL = os.environ.get("ARNP_NOTEBOOK_SMALL") == "1"
N_SCENARIOS, STEPS = (40, 150) if SMALL else (300, 2000)

# %% [markdown]
# ## Data: the built-in simulator, split by scenario

# %%
data = simulate(n_scenarios=N_SCENARIOS, seed=0).with_split(seed=0)
tasks = {s: TaskSet(data.split(s), TaskConfig(protocol="causal")) for s in ("train", "val", "test")}
print({s: len(t) for s, t in tasks.items()}, "scenarios")

# %% [markdown]
# ## Train the ARNP and a constant-velocity baseline

# %%
arnp = build("arnp", seed=0)
result = fit(arnp, tasks["train"], tasks["val"], FitConfig(steps=STEPS, val_every=50, seed=0),
             progress=False)
cv = build("cv")
fit(cv, tasks["train"], tasks["val"], FitConfig(seed=0), progress=False)
print(f"{result.steps_per_second:.1f} steps/s, best validation NLL {result.best_val_nll:.3f}")

# %% [markdown]
# ## Predict the test forecasts and compare

# %%
batch = tasks["test"].batch(tasks["test"].eval_pairs)
rows = {}
for name, model in (("arnp", arnp), ("cv", cv)):
    p = predict(model, batch, num_samples=32, seed=0)
    m = horizon_metrics(p.loc, p.scale, p.samples, batch.yt, p.mask, batch.lead, (1.0, 3.0))
    nll = float(-log_likelihood(model, batch, prediction=p).mean())
    rows[name] = {"lat_rmse_1s": m[1.0]["lateral_rmse"], "lat_rmse_3s": m[3.0]["lateral_rmse"],
                  "coverage_90_3s": m[3.0]["coverage_90"], "nll": nll}
    if name == "arnp":
        i = int(torch.argmin(batch.t0.abs()))
        plot_fan_chart(batch.yc[i], batch.yt[i], p.mean[i], p.std[i], "fan_chart.png",
                       title=f"ARNP forecast, {batch.scenario[i]}")
for name, r in rows.items():
    print(name, {k: round(v, 3) for k, v in r.items()})

# %% [markdown]
# ## Checks

# %%
for r in rows.values():
    assert all(torch.isfinite(torch.tensor(v)) for v in r.values())
    assert 0.0 <= r["coverage_90_3s"] <= 1.0
assert rows["arnp"]["lat_rmse_1s"] < 1.0
if not SMALL:  # trained long enough to beat the physics floor
    assert rows["arnp"]["lat_rmse_3s"] < rows["cv"]["lat_rmse_3s"]
    assert rows["arnp"]["nll"] < rows["cv"]["nll"]
