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
# on a few US-101 scenarios, and trained on those few alone. Last, a real site: the real NGSIM
# I-80 lane changes (`ARNP_DATA` pointing at the folder holding
# `ngsim_i80_lane_change_kinematics`; the section says so and is skipped when they are absent),
# met by a model trained on the simulator and adapted with a few real scenarios.
# `ARNP_NOTEBOOK_SMALL=1` (set by the tests) runs a small setting.

# %%
import copy
import os
from dataclasses import replace
from pathlib import Path

import torch

from arnp_pyro.data import TaskConfig, TaskSet, read_kinematics_folder, simulate
from arnp_pyro.inference import FitConfig, fit, log_likelihood, predict
from arnp_pyro.inference.svi import FINETUNE_LR
from arnp_pyro.experiments.sim2real import sim_to_real
from arnp_pyro.models import build
from arnp_pyro.plotting import plot_curve

torch.set_num_threads(int(os.environ.get("ARNP_THREADS", "2")))  # tests: one per worker
SMALL = os.environ.get("ARNP_NOTEBOOK_SMALL") == "1"
N_SCENARIOS, STEPS, N_NEW, FT_STEPS = (40, 150, 5, 60) if SMALL else (300, 2000, 10, 300)
# the small setting also narrows ARNP's networks (the paper's sizes otherwise)
NET = {"rnn_hidden": 16, "hidden": [32, 32], "decoder_hidden": [32], "latent_dim": 8,
       "n_heads": 2} if SMALL else None  # fmt: skip
root = os.environ.get("ARNP_DATA")
REAL = Path(root) / "ngsim_i80_lane_change_kinematics" if root else None
REAL = REAL if REAL is not None and (REAL / "leftlc_i80.csv").exists() else None
tc = TaskConfig(protocol="causal", eval_t0_step_s=1.0)

# %%
data = simulate(n_scenarios=N_SCENARIOS, seed=0).with_split(seed=0)
tasks = {s: TaskSet(data.split(s), tc) for s in ("train", "val", "test")}
models = {"arnp": build("arnp", NET, seed=0), "cv": build("cv", seed=0)}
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
fit(finetuned, new_train, new_val, FitConfig(steps=FT_STEPS, lr=FINETUNE_LR, val_every=20, seed=0),
    progress=False)
scratch = build("arnp", NET, seed=0)
fit(scratch, new_train, new_val, FitConfig(steps=FT_STEPS, val_every=20, seed=0), progress=False)
site = {"zero-shot (I-80 only)": score(models["arnp"]), "fine-tuned": score(finetuned),
        "US-101 scenarios alone": score(scratch), "cv": score(models["cv"])}
print(f"{len(new_train)} US-101 training scenarios;", {k: round(v, 3) for k, v in site.items()})

# %% [markdown]
# ## A real site: NGSIM I-80, from a few real scenarios
#
# The real files hold the ego's motion only, so the simulated training set is made ego-only too
# (`inference.sim2real`). For N real training scenarios: the simulator's model as it is
# (`sim`), fine-tuned on the N (`sim+finetune`), trained on the N alone (`real-only`), and
# constant velocity with its spread fitted on them (`cv`), all scored on the same real test
# scenarios. On the full setting (`arnp reproduce --sim2real`) the README reports these curves.

# %%
real_curves = None
if REAL is None:
    print("(no real data: set ARNP_DATA to the folder holding ngsim_i80_lane_change_kinematics)")
else:
    real = read_kinematics_folder(REAL).with_split(seed=0)
    s2r = sim_to_real(real, "sim2real_out", "arnp", n_scenarios=N_SCENARIOS, steps=STEPS,
                      finetune_steps=FT_STEPS, sizes=(0, 5, 20) if SMALL else (0, 5, 10, 25, 50),
                      num_samples=16, eval_t0_step_s=1.0, model_config=NET)  # fmt: skip
    real_curves = {
        v: ([max(int(n), 1) for n, row in s2r["curves"].items() if v in row],
            [row[v]["lateral_rmse"]["3"] for row in s2r["curves"].values() if v in row])
        for v in ("sim", "sim+finetune", "real-only", "cv")
    }  # fmt: skip
    print(s2r["real_scenarios"], {v: [round(y, 3) for y in ys] for v, (_, ys) in
                                  real_curves.items()})  # fmt: skip
    plot_curve(real_curves, "few_shot_real.png", "real I-80 training scenarios (0 plotted at 1)",
               "lateral RMSE at 3 s (m)", logx=True)  # fmt: skip

# %% [markdown]
# ## Checks

# %%
assert all(torch.isfinite(torch.tensor(v)).all() for v in nll.values())
assert nll["arnp"][-1] < nll["arnp"][0]  # the whole context is worth more than its last point
assert all(torch.isfinite(torch.tensor(v)) for v in site.values())
assert site["fine-tuned"] < site["US-101 scenarios alone"] + 0.5
assert os.path.getsize("few_shot_context.png") > 5_000
if real_curves is not None:
    assert all(torch.isfinite(torch.tensor(ys)).all() for _, ys in real_curves.values())
    rows = s2r["curves"]
    # the simulator's model on real context beats a model learned from 5 real scenarios alone
    # (small setting, 60c8beb: 0.945 against 1.043 m), and fine-tuning on 20 lowers its real NLL
    # (3.01 to 2.34); measured, not assumed: the zero-shot NLL is still worse than constant
    # velocity's
    assert rows["5"]["sim"]["lateral_rmse"]["3"] < rows["5"]["real-only"]["lateral_rmse"]["3"]
    last = rows[str(max(int(n) for n in rows))]
    assert last["sim+finetune"]["nll_per_point"] < last["sim"]["nll_per_point"]
    assert os.path.getsize("few_shot_real.png") > 5_000
