"""Sim-to-real: train on simulated I-80 lane changes, evaluate on real ones, adapt with a few.

The real I-80 files hold the ego's motion only, so the simulated training set is made ego-only
too (:meth:`ScenarioSet.ego_only`) and the ``causal`` protocol is used: the same inputs in
simulation and in reality. For each number N of real training scenarios (0, 5, 10, 25, 50, all):

* ``sim`` : the simulator-trained model as it is, conditioned on each real forecast's own
  context (context-only adaptation; it does not depend on N);
* ``sim+finetune`` : that model after ``finetune_steps`` more SVI steps on the N real scenarios;
* ``real-only`` : the same model trained from scratch on the N real scenarios;
* ``cv`` : constant velocity with its spread fitted on the N real scenarios (on simulated
  residuals for N = 0).

All are evaluated on the same real test scenarios. ``model_config`` (the model's constructor
keywords), ``sim_config`` (``SimConfig`` overrides of the simulated set) and ``fit_config``
(``FitConfig`` overrides of the training from scratch, the simulator-trained and the real-only
models alike, e.g. ``{"lr_decay": 0.99923}``: the learning rate falls tenfold over 3000 steps;
fine-tuning keeps its own short schedule) are part of the run folders' names,
so a change of any trains anew instead of reusing another setting's model.
The zero-shot 90 % coverage at 3 s comes with its 95 % interval over real test scenarios.
"""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

from arnp_pyro.data import ScenarioSet, TaskConfig, TaskSet, simulate
from arnp_pyro.inference.compare import coverage_bootstrap
from arnp_pyro.inference.evaluate import collect, manoeuvre_scaling, spread_scaled
from arnp_pyro.inference.metrics import horizon_metrics, trajectory_metrics
from arnp_pyro.inference.svi import FINETUNE_LR, FitConfig, fit, fit_config_for

from .common import fit_or_reuse

__all__ = ["sim_to_real", "sim_fit_config", "simulated_set", "settings_digest"]


def simulated_set(
    cache: Path, n_scenarios: int, seed: int, regime: str, ego_only: bool, progress: bool = False,
    workers: int = 1, **sim_config,
) -> ScenarioSet:  # fmt: skip
    """The simulated training set of a sim-to-real run (scenarios drawn with ``seed + 1``,
    split with ``seed``; ``sim_config``: SimConfig overrides), made once (in ``workers``
    processes: the same set whatever the count) and kept in ``cache``."""
    if cache.exists():
        return ScenarioSet.load(cache)
    sim = simulate(n_scenarios=n_scenarios, seed=seed + 1, regime=regime, progress=progress,
                   workers=workers, **sim_config)  # fmt: skip
    sim = (sim.ego_only() if ego_only else sim).with_split(seed=seed)
    sim.save(cache)
    return sim


def settings_digest(d: dict) -> str:
    """A short name of a settings dict: 8 hex digits of its JSON, keys sorted."""
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:8]


def sim_fit_config(steps: int, seed: int, overrides: dict | None = None) -> FitConfig:
    """The FitConfig of the simulator-trained model: :func:`fit_config_for` ``(steps, seed)``
    with ``overrides`` (``FitConfig`` fields other than ``steps`` and ``seed``, which have their
    own arguments). :func:`sim_to_real` calls it first, so bad overrides are refused before any
    work; the real-only models take the same overrides on FitConfig's own defaults."""
    over = dict(overrides or {})
    own = sorted({"steps", "seed"} & set(over))
    if own:
        raise ValueError(f"fit_config: {', '.join(own)} come from their own arguments, not here")
    try:
        return fit_config_for(steps, seed, **over)
    except (TypeError, ValueError) as e:
        raise ValueError(f"fit_config: {e}") from None


def _score(model, tasks, num_samples, seed) -> dict:
    return _score_forecasts(collect(model, tasks, num_samples, seed), seed)


def _score_forecasts(f, seed) -> dict:
    ph = horizon_metrics(f.loc, f.scale, f.samples, f.y, f.mask, f.lead, (1.0, 2.0, 3.0, 4.0))
    tr = trajectory_metrics(f.loc, f.scale, f.samples, f.y, f.mask)
    cov = coverage_bootstrap(f, 3.0, 0.9, seed=seed)
    return {
        "lateral_rmse": {f"{h:g}": ph[h]["lateral_rmse"] for h in ph},
        "lateral_mean_error": {f"{h:g}": ph[h]["lateral_mean_error"] for h in ph},
        "coverage_90_3s": ph.get(3.0, {}).get("coverage_90"),
        "coverage_90_3s_ci95": cov["ci95"] if cov else None,
        "nll_per_point": tr["nll_per_point"],
        "n_forecasts": tr["n_tasks"],
    }


def sim_to_real(
    real: ScenarioSet,
    out_dir,
    model_name: str = "arnp",
    n_scenarios: int = 600,
    steps: int = 3000,
    finetune_steps: int = 500,
    sizes=(0, 5, 10, 25, 50, None),
    seed: int = 0,
    num_samples: int = 32,
    eval_t0_step_s: float = 0.5,
    progress: bool = False,
    regime: str = "i80",
    history_s: float = 3.0,
    horizon_s: float = 4.0,
    model_config: dict | None = None,
    sim_config: dict | None = None,
    fit_config: dict | None = None,
) -> dict:
    from arnp_pyro.models import build

    model_config, sim_config = dict(model_config or {}), dict(sim_config or {})
    fit_config = dict(fit_config or {})
    sim_fit = sim_fit_config(steps, seed, fit_config)  # refuses bad keys before any work

    out = Path(out_dir)
    tc = TaskConfig(
        protocol="causal",
        history_s=history_s,
        horizon_s=horizon_s,
        eval_t0_step_s=eval_t0_step_s,
    )
    if not set(real.scenarios["split"]) >= {"train", "val", "test"}:
        real = real.with_split(seed=seed)
    real_train = real.split("train")
    real_val = TaskSet(real.split("val"), tc)
    real_test = TaskSet(real.split("test"), tc)
    # the simulator with what the real set has: neighbours only where the real data has them
    ego_only = not real.has_neighbours
    tag = "egoonly" if ego_only else "neighbours"
    sim_d = f"-{settings_digest(sim_config)}" if sim_config else ""
    cache = out / "data" / f"sim-{regime}-{tag}-v2-n{n_scenarios}-s{seed}{sim_d}"
    sim = simulated_set(cache, n_scenarios, seed, regime, ego_only, progress, **sim_config)
    s_tr, s_va = TaskSet(sim.split("train"), tc), TaskSet(sim.split("val"), tc)
    every = max(10, min(250, steps // 6))
    # named by everything the simulated model depends on, so another n_scenarios, simulator setting,
    # model setting or training setting never reuses it
    sim_tag = f"{regime}-{tag}-n{n_scenarios}{sim_d}-h{history_s:g}-H{horizon_s:g}"
    fit_d = f"-fit{settings_digest(fit_config)}" if fit_config else ""
    sim_tag += fit_d
    name = model_name + (f"-{settings_digest(model_config)}" if model_config else "")
    sim_model = fit_or_reuse(
        build(model_name, model_config, seed=seed),
        s_tr,
        s_va,
        sim_fit,
        out / "runs" / "sim2real" / f"{name}-sim-{sim_tag}",
        progress,
    )
    cv_sim = build("cv")
    fit(cv_sim, s_tr, s_va, FitConfig(seed=seed), progress=False)
    ids = list(real_train.scenarios["scenario_id"])
    f_sim = collect(sim_model, real_test, num_samples, seed)  # the zero-shot forecasts
    res = {
        "model": model_name,
        "model_config": model_config,
        "protocol": "causal",
        "n_sim_scenarios": n_scenarios,
        "sim_config": sim_config,
        "fit_config": fit_config,
        "regime": regime,
        "simulated_neighbours": not ego_only,
        "real_scenarios": {k: int(v) for k, v in real.scenarios["split"].value_counts().items()},
        "sim": _score_forecasts(f_sim, seed),
        "curves": {},
    }
    # the same forecasts with their spread fitted on the simulated validation crossings
    # (evaluate.manoeuvre_scaling): still zero-shot, since no real data is used
    try:
        factors = manoeuvre_scaling(collect(sim_model, s_va, num_samples, seed + 7919))
    except ValueError:  # no simulated validation crossing to fit on (a tiny simulated set)
        factors = None
    res["sim_manoeuvre_scaled"] = (
        None if factors is None else _score_forecasts(spread_scaled(f_sim, factors), seed)
    )
    ft_every = max(10, min(250, finetune_steps // 4))
    for n in sizes:
        n_eff = len(ids) if n is None else min(n, len(ids))
        key = str(n_eff)
        row = {"sim": res["sim"]}
        if n_eff == 0:
            if res["sim_manoeuvre_scaled"] is not None:
                row["sim, spread fitted on simulated crossings"] = res["sim_manoeuvre_scaled"]
            row["cv"] = _score(cv_sim, real_test, num_samples, seed)
            res["curves"][key] = row
            continue
        tr_n = TaskSet(real_train.subset(ids[:n_eff]), tc)
        ft = copy.deepcopy(sim_model)  # keeps the simulator's normaliser
        ft = fit_or_reuse(
            ft,
            tr_n,
            real_val,
            FitConfig(
                steps=finetune_steps,
                lr=FINETUNE_LR,
                val_every=ft_every,
                log_every=ft_every,
                checkpoint_every=ft_every,
                seed=seed,
            ),
            out / "runs" / "sim2real" / f"{name}-finetune-{n_eff}-from-{sim_tag}",
            progress,
        )
        row["sim+finetune"] = _score(ft, real_test, num_samples, seed)
        scratch = fit_or_reuse(
            build(model_name, model_config, seed=seed),
            tr_n,
            real_val,
            FitConfig(
                steps=steps,
                val_every=every,
                log_every=every,
                checkpoint_every=every,
                seed=seed,
                **fit_config,
            ),
            out / "runs" / "sim2real" / f"{name}-real-{n_eff}{fit_d}",
            progress,
        )
        row["real-only"] = _score(scratch, real_test, num_samples, seed)
        cv = build("cv")
        fit(cv, tr_n, None, FitConfig(seed=seed), progress=False)
        row["cv"] = _score(cv, real_test, num_samples, seed)
        res["curves"][key] = row
    return res
