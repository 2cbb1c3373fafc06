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
# # Few-shot adaptation: context points one by one, and a new site from a few scenarios
#
# A neural process conditions on its context: whether its forecasts improve as more of the ego's
# recent past arrives is measured here, with the forecasts of held-out scenarios made from only
# the last k context points (the rest masked), k = 1 ... 30. (With k = 1 the constant-velocity
# mean function has no velocity to extrapolate, so the NLL explodes: the mean function needs two
# points.) Then the model
# trained on the simulator's I-80 regime meets its faster US-101 regime: zero-shot, fine-tuned
# on a few US-101 scenarios, and trained on those few alone. `ARNP_NOTEBOOK_SMALL=1` (set by the
# tests) runs a small setting.

# %%
import copy
import os
from dataclasses import replace

import torch

from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit, log_likelihood, predict
from arnp_pyro.models import build
from arnp_pyro.plotting import plot_curve

torch.set_num_threads(2)
SMALL = os.environ.get("ARNP_NOTEBOOK_SMALL") == "1"
N_SCENARIOS, STEPS, N_NEW, FT_STEPS = (40, 150, 5, 60) if SMALL else (300, 2000, 10, 300)
tc = TaskConfig(protocol="causal", eval_t0_step_s=1.0)

# %%
data = simulate(n_scenarios=N_SCENARIOS, seed=0).with_split(seed=0)
tasks = {s: TaskSet(data.split(s), tc) for s in ("train", "val", "test")}
models = {name: build(name, seed=0) for name in ("arnp", "cv")}
for m in models.values():
    fit(m, tasks["train"], tasks["val"], FitConfig(steps=STEPS, val_every=50, seed=0),
        progress=False)

# %% [markdown]
# ## Context points arriving one by one

# %%
batch = tasks["test"].batch(tasks["test"].eval_pairs)
Nc = batch.mask_c.shape[1]
ks = [1, 2, 5, 10, 20, Nc]
nll = {name: [] for name in models}
for k in ks:
    keep = torch.zeros_like(batch.mask_c)
    keep[:, Nc - k:] = True  # the newest k points (time runs oldest first)
    b = replace(batch, mask_c=batch.mask_c & keep)
    for name, m in models.items():
        nll[name].append(float(-log_likelihood(m, b, 16, seed=0).mean()))
print({name: [round(v, 3) for v in vals] for name, vals in nll.items()})
plot_curve({name: (ks, vals) for name, vals in nll.items()}, "few_shot_context.png",
           "context points (newest k of the last 3 s)", "NLL per target point", logx=True)

# %% [markdown]
# ## A new site: the simulator's US-101 regime (faster traffic)

# %%
new = simulate(n_scenarios=N_NEW + 12, seed=1, regime="us101").with_split(seed=1)
new_train = TaskSet(new.split("train"), tc)
new_val, new_test = TaskSet(new.split("val"), tc), TaskSet(new.split("test"), tc)
test_batch = new_test.batch(new_test.eval_pairs)


def score(m):
    p = predict(m, test_batch, 16, seed=0)
    return float(-log_likelihood(m, test_batch, prediction=p).mean())


finetuned = copy.deepcopy(models["arnp"])  # keeps the I-80 normaliser and weights
fit(finetuned, new_train, new_val, FitConfig(steps=FT_STEPS, lr=3e-4, val_every=20, seed=0),
    progress=False)
scratch = build("arnp", seed=0)
fit(scratch, new_train, new_val, FitConfig(steps=FT_STEPS, val_every=20, seed=0), progress=False)
site = {"zero-shot (I-80 only)": score(models["arnp"]), "fine-tuned": score(finetuned),
        "US-101 scenarios alone": score(scratch), "cv": score(models["cv"])}
print(f"{len(new_train)} US-101 training scenarios;", {k: round(v, 3) for k, v in site.items()})

# %% [markdown]
# ## Checks

# %%
assert all(torch.isfinite(torch.tensor(v)).all() for v in nll.values())
assert nll["arnp"][-1] < nll["arnp"][0]  # the whole context is worth more than its last point
assert all(torch.isfinite(torch.tensor(v)) for v in site.values())
assert site["fine-tuned"] < site["US-101 scenarios alone"] + 0.5
assert os.path.getsize("few_shot_context.png") > 5_000
