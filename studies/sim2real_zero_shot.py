"""Why is the zero-shot sim-to-real coverage low? One model trained on simulated I-80 lane
changes (ego only, ``causal``), scored by manoeuvre phase on simulated training scenarios,
simulated test scenarios and the real I-80 test split, raw and after variance scaling fitted on
*simulated* validation forecasts (so no real data is used). ``crossing_scaled`` is the score
after a second spread scaling, fitted so that the 90 % intervals of the simulated validation
crossings cover 0.90 (:func:`arnp_pyro.inference.recalibration.fit_coverage_scaling`), and
applied to every forecast: also zero-shot.

If the crossing-phase coverage is as low on the simulated training data as on the real test
data, the shortfall is the model's calibration on the manoeuvre, not the simulator's realism.
Beside the 90 % coverage, "all" reports the central 50 % coverage, the quantile calibration
error, the 90 % interval's width and the CRPS at 3 s, so a change of the predictive's shape
shows.

    python studies/sim2real_zero_shot.py --out runs/s2r-3000 \
        --n-scenarios 3000 --steps 3000 \
        --data ../shared/data/ngsim_i80_lane_change_kinematics \
        [--model arnp --config '{"latent": false}'] [--fit-config '{"objective": "meanfield"}']
        [--model-seed 1]  [--ensemble-seeds 0,1,2  (after the seeds' runs: their mixture)]

Writes ``OUT/result.json``; a rerun reuses the simulated set and the trained run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

__all__ = ["main"]


def _one_lane(sset) -> set:
    """The scenarios that are lane keeps or changes of about one lane (``one_lane`` of
    :func:`arnp_pyro.data.stats.shift_class`)."""
    from arnp_pyro.data.stats import net_shift_lanes, shift_class

    sc = sset.scenarios
    keeps = set(sc.loc[sc["kind"] == "keep", "scenario_id"])
    return keeps | {s for s, v in net_shift_lanes(sset).items() if shift_class(v) == "one_lane"}


def _crossing_scaled(f, factors) -> dict:
    """Coverage at 3 s after the spread scaling fitted on simulated validation crossings, over
    all forecasts (with its interval over scenarios) and by phase."""
    from arnp_pyro.inference.compare import coverage_bootstrap
    from arnp_pyro.inference.evaluate import scores, spread_scaled

    g = spread_scaled(f, factors)
    sc = scores(g, (3.0,))
    keys = ("coverage_90", "coverage_50_lateral", "sharpness_90_lateral", "crps_lateral")
    out = {"all": {k: sc["per_horizon"][3.0][k] for k in keys}}
    out["all"]["coverage_90_ci95"] = coverage_bootstrap(g, 3.0, 0.9)["ci95"]
    out["all"]["nll_lateral"] = sc["per_horizon"][3.0]["nll_lateral"]
    for p, v in sc["per_phase"].items():
        if 3.0 in v["per_horizon"]:
            h = v["per_horizon"][3.0]
            out[p] = {"n": h["n"], "coverage_90": h["coverage_90"]}
    return out


def _row(f, factors, one_lane: set, cross_factors=None) -> dict:
    from arnp_pyro.inference.compare import coverage_bootstrap
    from arnp_pyro.inference.evaluate import scores
    from arnp_pyro.inference.metrics import horizon_metrics
    from arnp_pyro.inference.recalibration import apply_variance_scaling

    sc = scores(f, (3.0,))
    lo, scl = apply_variance_scaling(f.loc, f.scale, factors)
    scaled = horizon_metrics(lo, scl, f.samples, f.y, f.mask, f.lead, (3.0,))[3.0]
    pick = ("n", "lateral_rmse", "coverage_90")
    # the shape of the predictive, beside its 90 % coverage: the central 50 % interval, the
    # mean miscalibration over 19 quantile levels, the 90 % interval's width and the CRPS (a
    # heavier tail can buy 90 % coverage with a centre that is too narrow)
    shape = ("coverage_50_lateral", "qce_lateral", "sharpness_90_lateral", "crps_lateral")
    out = {"all": {k: sc["per_horizon"][3.0][k] for k in pick + shape}}
    out["all"]["coverage_90_variance_scaled"] = scaled["coverage_90"]
    out["all"]["coverage_90_ci95"] = coverage_bootstrap(f, 3.0, 0.9)["ci95"]  # over scenarios
    out["nll_per_point"] = sc["trajectory"]["nll_per_point"]
    for g, v in sc["per_phase"].items():
        if 3.0 in v["per_horizon"]:
            out[g] = {k: v["per_horizon"][3.0][k] for k in pick + shape}
    # a diagnostic slice, not the headline: the forecasts of keeps and one-lane changes only
    idx = [i for i, s in enumerate(f.scenario) if s in one_lane]
    if idx and len(idx) < len(f.scenario):
        g = f.select(idx)
        c = coverage_bootstrap(g, 3.0, 0.9)
        out["one_lane_changes_and_keeps"] = {
            "n": c["n_forecasts"],
            "n_scenarios": c["n_scenarios"],
            "coverage_90": c["coverage"],
            "coverage_90_ci95": c["ci95"],
        }
    if cross_factors is not None:
        out["crossing_scaled"] = _crossing_scaled(f, cross_factors)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the real I-80 kinematics folder")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n-scenarios", "--n-sim", dest="n_scenarios", type=int, default=600,
                    help="simulated scenarios (--n-sim: the old name)")  # fmt: skip
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--model", default="arnp")
    ap.add_argument("--config", default="{}", help="model config as JSON")
    ap.add_argument("--sim-config", default="{}", help="SimConfig overrides as JSON")
    ap.add_argument(
        "--fit-config", default="{}", help="FitConfig overrides as JSON (objective, particles...)"
    )
    ap.add_argument(
        "--real-split",
        default="test",
        choices=("train", "val", "test"),
        help="the real split scored (choose simulator settings on val, report test)",
    )
    ap.add_argument("--eval-scenarios", type=int, default=300, help="simulated, per split")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--model-seed",
        type=int,
        default=None,
        help="seeds the model's weights and training alone (default --seed; the data, splits "
        "and evaluation draws stay those of --seed)",
    )
    ap.add_argument(
        "--ensemble-seeds",
        default="",
        help="comma-separated model seeds of finished runs (e.g. 0,1,2): score their "
        "equal-weight mixture instead of one model (nothing is trained)",
    )
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)

    from arnp_pyro.data import TaskConfig, TaskSet, load_any
    from arnp_pyro.experiments.sim2real import settings_digest as _digest
    from arnp_pyro.experiments.sim2real import simulated_set
    from arnp_pyro.inference.checkpoint import completed_run, load_run, read_run_config
    from arnp_pyro.inference.evaluate import collect, manoeuvre_scaling, mixture
    from arnp_pyro.inference.metrics import horizon_index
    from arnp_pyro.inference.recalibration import fit_variance_scaling
    from arnp_pyro.inference.svi import fit, fit_config_for
    from arnp_pyro.models import build

    out = Path(a.out)
    tc = TaskConfig(protocol="causal", history_s=3.0, horizon_s=4.0, eval_t0_step_s=0.5)
    real = load_any(a.data, split_seed=None).with_split(seed=a.seed)
    sim_config = json.loads(a.sim_config)
    sim_tag = "" if not sim_config else "-" + _digest(sim_config)
    cache = out / f"sim-i80-egoonly-n{a.n_scenarios}-s{a.seed}{sim_tag}"
    sim = simulated_set(cache, a.n_scenarios, a.seed, "i80", True, True, **sim_config)

    def first_set(split):
        ids = list(sim.split(split).scenarios["scenario_id"])[: a.eval_scenarios]
        return sim.split(split).subset(ids)

    def first(split):
        return TaskSet(first_set(split), tc)

    train, val = TaskSet(sim.split("train"), tc), TaskSet(sim.split("val"), tc)
    config, fit_over = json.loads(a.config), json.loads(a.fit_config)
    fit_tag = "" if not fit_over else "-fit" + _digest(fit_over)
    stem = f"run-{a.model}-{_digest(config)}-steps{a.steps}{sim_tag}{fit_tag}"

    def _finished(r: Path) -> bool:  # trained to the end (a killed run keeps its best.pt)
        return (r / "best.pt").exists() and bool(read_run_config(r).get("completed"))

    def run_dir(model_seed):  # None: the run seeded with --seed (no tag)
        return out / (stem if model_seed is None else f"{stem}-ms{model_seed}")

    ms = a.seed if a.model_seed is None else a.model_seed
    if a.ensemble_seeds:
        seeds = [int(v) for v in a.ensemble_seeds.split(",")]
        # seed --seed's run may have been trained without --model-seed (no tag) or with it
        runs = [
            run_dir(None) if s == a.seed and not _finished(run_dir(s)) else run_dir(s)
            for s in seeds
        ]
        for s, r in zip(seeds, runs, strict=True):
            if not _finished(r):
                raise SystemExit(f"{r} has no finished run: run this first with --model-seed {s}")
        name = f"ensemble-{stem}-ms{'_'.join(map(str, seeds))}"
    else:
        runs = [run_dir(a.model_seed)]
        model = build(a.model, config, seed=ms)
        fc = fit_config_for(a.steps, ms, **fit_over)
        if not completed_run(runs[0], fc, train.config, model):  # an interrupted run goes on
            resume = (runs[0] / "checkpoint.pt").exists()
            fit(model, train, val, fc, run_dir=runs[0], progress=True, resume=resume)
        name = runs[0].name
    models = [load_run(r)[0] for r in runs]

    def forecasts(tasks, seed):  # one model's, or the equal mixture of the ensemble's
        return mixture([collect(m, tasks, 32, seed) for m in models])

    fv = forecasts(first("val"), a.seed + 7919)
    factors = fit_variance_scaling(fv.loc, fv.scale, fv.y, fv.mask)
    # the spread that makes the simulated validation crossings' 90 % intervals cover 0.90 (the
    # manoeuvre, where the model is least calibrated on its own simulator), applied to every
    # forecast: fitted on simulated data alone, so the real scores stay zero-shot
    cross_factors = manoeuvre_scaling(fv, 0.9)
    j3 = horizon_index(fv.lead, 3.0)
    res = {"model": a.model, "config": config, "fit_config": fit_over,
           "model_seed": seeds if a.ensemble_seeds else ms,
           "n_scenarios": a.n_scenarios, "steps": a.steps, "sim_config": sim_config,
           "real_split": a.real_split,
           "crossing_scaling_3s": [float(v) for v in cross_factors[j3]]}  # fmt: skip
    for key, sset in (
        ("sim_train", first_set("train")),
        ("sim_test", first_set("test")),
        ("real_" + a.real_split, real.split(a.real_split)),
    ):
        res[key] = _row(forecasts(TaskSet(sset, tc), a.seed), factors, _one_lane(sset),
                        cross_factors)  # fmt: skip
    (out / f"result-{name}-real{a.real_split}.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
