"""The ``arnp`` command line: argument parsing only; the work is done by the library."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]

REAL_I80 = "ngsim_i80_lane_change_kinematics"


def _real_folder(arg: str | None) -> Path | None:
    """The real I-80 kinematics folder: ``--real``, else ``$ARNP_DATA/ngsim_i80_...``."""
    if arg:
        p = Path(arg)
        if not p.exists():
            raise FileNotFoundError(f"--real {arg}: no such folder")
        return p
    root = os.environ.get("ARNP_DATA")
    if root and (Path(root) / REAL_I80).exists():
        return Path(root) / REAL_I80
    return None


def _device(text: str) -> str:
    """An argparse type: a torch device this machine has (``cpu``, ``cuda``, ``cuda:N``,
    ``mps``), refused up front otherwise."""
    import argparse

    import torch

    try:
        d = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a device (cpu, cuda, cuda:N, mps)"
        ) from None
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: no CUDA device on this machine")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(
                f"{text!r}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    elif d.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: MPS is not available on this machine")
    elif d.type != "cpu":
        raise argparse.ArgumentTypeError(f"{text!r}: choose cpu, cuda, cuda:N or mps")
    return str(d)


def _range(kind, lo=None, hi=None, what=""):
    """An argparse type: ``kind`` within [lo, hi], refused up front with the range named."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"{v} is out of range: {what or 'must be'} {rng}")
        return v

    return parse


def _json_object(text: str) -> dict:
    """An argparse type: a JSON object (parsed as data), refused up front otherwise."""
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON: {e}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object")
    return v


POS_INT = _range(int, 1)
NONNEG_INT = _range(int, 0)
POS_FLOAT = _range(float, 1e-12)


def _model_names() -> list[str]:
    from .models import REGISTRY

    return sorted(REGISTRY)


def _model_list(text: str) -> tuple:
    """An argparse type: comma-separated registry names, refused up front when one is unknown."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in _model_names()]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown model(s) {unknown or [text]}; known: {', '.join(_model_names())}"
        )
    return names


def cmd_simulate(a) -> int:
    from .data.simulator import SimConfig, simulate

    base = dict(n_scenarios=a.n_scenarios, seed=a.seed, regime=a.regime, noise=a.noise)
    clash = sorted(set(a.config or {}) & set(base))
    if clash:
        raise ValueError(f"--config: set {clash} with their own options")
    try:
        cfg = SimConfig(**base, **(a.config or {}))
    except TypeError as e:
        raise ValueError(f"--config: {e}") from None
    sset = simulate(cfg, progress=not a.quiet)
    if a.out:
        sset.save(a.out)
        print(f"wrote {len(sset)} scenarios to {a.out}")
    if a.stats or not a.out:
        _print_stats(sset, a.real)
    return 0


def _print_stats(sset, real_arg=None) -> None:
    from .data.kinematics import real_i80_samples
    from .data.stats import (
        compare_table,
        ks_statistics,
        lane_change_samples,
        samples,
        shift_classes,
        summarise,
    )

    sim_seqs, sim_speeds = lane_change_samples(sset)
    folder = _real_folder(real_arg)
    real = real_i80_samples(folder) if folder else None
    if sim_seqs:
        print(compare_table(summarise(sim_seqs, sim_speeds), summarise(*real) if real else None))
    if real is None:
        print("(real I-80 statistics not shown: pass --real FOLDER or set ARNP_DATA)")
    elif sim_seqs:
        ks = ks_statistics(samples(sim_seqs, sim_speeds), samples(*real))
        print(
            "two-sample Kolmogorov-Smirnov statistic against the real I-80 changes: "
            + ", ".join(f"{k} {v:.3f}" for k, v in ks.items())
        )
    _print_cv_deviation(sset, folder)
    print(f"kinds: {sset.kind_counts()}")
    if sim_seqs:
        print(f"lane changes by net lateral shift (in lane widths): {shift_classes(sset)}")
    tr = sset.tracks
    per = tr[~tr["is_ego"]].groupby("scenario_id")["agent_id"].nunique()
    print(
        f"other vehicles per scenario: median {float(per.median()) if len(per) else 0:.0f} "
        f"(scenarios with none: {len(sset) - len(per)})"
    )


def _print_cv_deviation(sset, folder) -> None:
    """The 3 s lateral deviation from constant velocity by phase, how much of it the history
    predicts, and how changes go on after their crossing, beside the real I-80 sequences' (the
    same stretch of forecast times). A set not read from kinematics files is also shown as
    their reader sees it (real extents, t = 0 at the half-shift instant), the like-for-like
    comparison of the by-phase figures."""
    from .data.kinematics import read_kinematics_folder, through_kinematics_reader
    from .data.stats import (
        after_crossing_motion,
        cv_deviation_predictability,
        cv_deviation_samples,
        cv_deviation_table,
        cv_t0_ranges,
    )

    real = read_kinematics_folder(folder) if folder else None
    rng = cv_t0_ranges(real) if real is not None else None
    here = cv_deviation_samples(sset, t0_range=rng)
    if not here:
        return
    print(cv_deviation_table(here, cv_deviation_samples(real) if real is not None else None))
    sets = [("this set", sset)]
    if real is not None and sset.meta.get("reader") != "kinematics":
        seen = through_kinematics_reader(sset, real)
        sets.append(("this set as the real files' reader sees it", seen))
    for name, d in (*sets, ("real I-80", real)):
        if d is None:
            continue
        p = cv_deviation_predictability(d, t0_range=None if d is real else rng)
        print(
            f"{name}: spread of the deviation the history leaves unexplained (cross-validated "
            "ridge regression on it; m): "
            + ", ".join(f"{k} {v['residual_sd']:.2f} of {v['sd']:.2f}" for k, v in p.items())
        )
        m = after_crossing_motion(d)
        if m["n"]:
            print(
                f"{name}: the 3 s after the crossing ({m['n']} changes): lateral speed reverses "
                f"{m['reversal']:.3f}, overshoots the end by > 0.3 m {m['overshoot']:.3f}, ends "
                f"back towards the origin lane {m['back']:.3f}; shift p10/p50/p90 "
                f"{m['shift_p10']:.2f} / {m['shift_p50']:.2f} / {m['shift_p90']:.2f} m"
            )


def cmd_ngsim_extract(a) -> int:
    from .data.ngsim import extract_ngsim

    lanes = tuple(int(x) for x in a.main_lanes.split(",")) if a.main_lanes else None
    counts, rep = extract_ngsim(
        a.input,
        a.out,
        site=a.site,
        main_lanes=lanes,
        keeps_per_change=None if a.keeps_per_change < 0 else a.keeps_per_change,
        seed=a.seed,
        progress=not a.quiet,
    )
    print(json.dumps(rep.as_dict(), indent=2))
    print(f"wrote {sum(counts.values())} scenarios {counts} to {a.out}")
    return 0


def cmd_import_mat(a) -> int:
    from .data.lcmat import read_lc_mat

    sset = read_lc_mat(a.input, crossing_index=a.crossing_index, lateral_sign=a.lateral_sign)
    sset.save(a.out)
    print(f"wrote {len(sset)} scenarios to {a.out}")
    return 0


def cmd_import_kinematics(a) -> int:
    from .data import read_kinematics_csv, read_kinematics_folder

    p = Path(a.input)
    sset = read_kinematics_folder(p) if p.is_dir() else read_kinematics_csv(p)
    sset.save(a.out)
    print(f"wrote {len(sset)} ego-only scenarios to {a.out}")
    return 0


def cmd_commonroad_import(a) -> int:
    from .data.commonroad import read_commonroad

    lanes = tuple(int(x) for x in a.main_lanes.split(",")) if a.main_lanes else None
    sset, rep = read_commonroad(
        a.input,
        main_lanes=lanes,
        min_track_s=a.min_track_s,
        split_seed=a.seed,
        progress=not a.quiet,
    )
    sset.save(a.out)
    print(json.dumps(rep.as_dict(), indent=2, default=str))
    print(f"wrote {len(sset)} scenarios {sset.kind_counts()} to {a.out}")
    return 0


def cmd_data_stats(a) -> int:
    from .data import load_any

    _print_stats(load_any(a.data), a.real)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="arnp", description=__doc__.split("\n")[0] if __doc__ else "")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate lane-change scenarios (the built-in data)")
    s.add_argument("--n-scenarios", type=POS_INT, default=200)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--regime", choices=["i80", "us101"], default="i80")
    s.add_argument("--noise", action="store_true", help="NGSIM-like measurement noise")
    s.add_argument("--out", help="scenario-set folder to write")
    s.add_argument(
        "--stats", action="store_true", help="print statistics beside the real I-80 ones"
    )
    s.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    s.add_argument(
        "--config",
        type=_json_object,
        default=None,
        help="JSON object of further SimConfig settings, e.g. '{\"p_abort\": 0.0}'",
    )
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    n = sub.add_parser("ngsim", help="real-data readers")
    nsub = n.add_subparsers(dest="ngsim_command", required=True)
    e = nsub.add_parser(
        "extract", help="lane changes and lane keeping from a raw NGSIM trajectory file"
    )
    e.add_argument("--input", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--site", choices=["i80", "us101", "default"])
    e.add_argument("--main-lanes", help="comma-separated main lane ids, e.g. 1,2,3,4,5")
    e.add_argument(
        "--keeps-per-change",
        type=float,
        default=1.0,
        help="lane-keeping windows kept per lane change (negative: keep them all)",
    )
    e.add_argument("--seed", type=int, default=0, help="draws the lane-keeping windows kept")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_ngsim_extract)
    m = nsub.add_parser("import-mat", help="an LC_NGSIM .mat scenario file")
    m.add_argument("--input", required=True)
    m.add_argument("--out", required=True)
    m.add_argument("--crossing-index", type=int, default=100)
    m.add_argument("--lateral-sign", type=float, default=1.0)
    m.set_defaults(func=cmd_import_mat)
    k = nsub.add_parser("import-kinematics", help="ego-kinematics CSV file or folder")
    k.add_argument("--input", required=True)
    k.add_argument("--out", required=True)
    k.set_defaults(func=cmd_import_kinematics)

    c = sub.add_parser("commonroad", help="CommonRoad scenario files (XML)")
    csub = c.add_subparsers(dest="commonroad_command", required=True)
    ci = csub.add_parser(
        "import", help="every vehicle of CommonRoad files as an ego, with its neighbours"
    )
    ci.add_argument("--input", required=True, help="a CommonRoad XML file or a folder of them")
    ci.add_argument("--out", required=True, help="scenario-set folder to write")
    ci.add_argument("--main-lanes", help="comma-separated main lane numbers (default by site)")
    ci.add_argument(
        "--min-track-s", type=POS_FLOAT, default=6.0, help="shortest piece of a track kept (s)"
    )
    ci.add_argument("--seed", type=int, default=0, help="split seed (train/val/test by map)")
    ci.add_argument("--quiet", action="store_true")
    ci.set_defaults(func=cmd_commonroad_import)

    d = sub.add_parser("stats", help="lane-change statistics of any data set")
    d.add_argument("--data", required=True)
    d.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    d.set_defaults(func=cmd_data_stats)

    t = sub.add_parser("train", help="train a registered model into a run directory")
    t.add_argument("--model", required=True, choices=_model_names(), help="registry name")
    t.add_argument("--data", help="any readable data set; default: simulate --sim-scenarios")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--steps", type=POS_INT, default=3000)
    t.add_argument("--batch-size", type=POS_INT, default=16)
    t.add_argument("--lr", type=POS_FLOAT, default=1e-3)
    t.add_argument("--protocol", choices=["causal", "paper"], default="causal")
    t.add_argument("--elbo", choices=["trace", "meanfield", "iwae"], default="trace")
    t.add_argument("--particles", type=POS_INT, default=1, help="samples of z per step")
    t.add_argument("--kl-anneal-steps", type=NONNEG_INT, default=0)
    t.add_argument("--patience", type=POS_INT, default=None)
    t.add_argument(
        "--model-config",
        type=_json_object,
        default=None,
        help="JSON object of model config overrides",
    )
    t.add_argument("--sim-scenarios", type=_range(int, 3), default=300)
    t.add_argument("--threads", type=POS_INT, default=None, help="torch threads (default: cores)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    t.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps")
    t.add_argument(
        "--distributed",
        action="store_true",
        help="data-parallel over the torchrun process group (launch with torchrun; rank 0 "
        "writes OUT; no validation or resumption)",
    )
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser("reproduce", help="the main job: train and compare every model")
    r.add_argument("--quick", action="store_true", help="small setting (< 5 min on 2 cores)")
    r.add_argument("--out", required=True)
    r.add_argument("--data", help="a data set instead of the simulator")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument(
        "--models", type=_model_list, help="comma-separated registry names (default: all)"
    )
    r.add_argument(
        "--protocols",
        default="causal,paper",
        help="comma-separated: causal, paper, causal-ego (causal without the other vehicles)",
    )
    r.add_argument(
        "--history-s", type=POS_FLOAT, default=None, help="seconds of history (default by data)"
    )
    r.add_argument("--horizon-s", type=POS_FLOAT, default=4.0, help="seconds of horizon")
    r.add_argument("--tuned", help="tuned.json of `arnp study`: each model's chosen settings")
    r.add_argument("--steps", type=POS_INT, default=None)
    r.add_argument("--n-scenarios", type=_range(int, 3), default=None)
    r.add_argument("--no-reuse", action="store_true", help="retrain even where runs exist")
    r.add_argument("--threads", type=POS_INT, default=None)
    r.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps")
    r.add_argument(
        "--data-efficiency",
        help="comma-separated training-set sizes of the data-efficiency curve (default by setting)",
    )
    r.add_argument("--data-efficiency-steps", type=POS_INT, default=None)
    r.add_argument(
        "--sim2real",
        action="store_true",
        help="with --data: also train on simulated data and adapt to the real set",
    )
    r.add_argument(
        "--sim2real-n-sim",
        type=POS_INT,
        default=None,
        help="simulated scenarios behind --sim2real (default 600, quick 150)",
    )
    r.add_argument(
        "--sim2real-steps",
        type=POS_INT,
        default=None,
        help="SVI steps of the simulator-trained and the real-only models (default: --steps)",
    )
    r.add_argument(
        "--sim2real-model-config",
        type=_json_object,
        default=None,
        help="JSON object of its model settings, e.g. '{\"latent\": false}'",
    )
    r.add_argument(
        "--sim2real-sim-config",
        type=_json_object,
        default=None,
        help="JSON object of SimConfig overrides of its simulated set",
    )
    r.add_argument(
        "--sim2real-fit-config",
        type=_json_object,
        default=None,
        help="JSON object of FitConfig overrides of its training from scratch (simulator-trained "
        "and real-only models), e.g. '{\"lr_decay\": 0.99923}'",
    )
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_reproduce)

    st = sub.add_parser(
        "study", help="equal tuning (Optuna), seeds with intervals and ARNP ablations"
    )
    st.add_argument("--out", required=True, help="study folder (resumes what is there)")
    st.add_argument("--data", help="a data set instead of the simulator")
    st.add_argument("--protocol", choices=["causal", "paper", "causal-ego"], default="causal")
    st.add_argument("--models", type=_model_list, help="comma-separated registry names")
    st.add_argument("--budget", type=POS_FLOAT, default=1.0, help="scales trials and steps")
    st.add_argument("--workers", type=POS_INT, default=1, help="processes sharing the study")
    st.add_argument("--trials", type=POS_INT, default=None, help="completed trials per model")
    st.add_argument("--trial-steps", type=POS_INT, default=None)
    st.add_argument("--final-steps", type=POS_INT, default=None)
    st.add_argument("--seeds", help="comma-separated training seeds (default 0,1,2)")
    st.add_argument("--n-scenarios", type=_range(int, 3), default=None)
    st.add_argument("--history-s", type=POS_FLOAT, default=None)
    st.add_argument("--seed", type=int, default=0, help="data, split and sampler seed")
    st.add_argument("--storage", help="Optuna storage URL (default sqlite:///OUT/study.db)")
    st.add_argument("--quiet", action="store_true")
    st.set_defaults(func=cmd_study)

    cs = sub.add_parser("cross-site", help="train on one site, test on another (every pair)")
    cs.add_argument("--out", required=True, help="output folder (reuses finished runs)")
    cs.add_argument(
        "--sites",
        default="sim:i80,sim:us101",
        help="comma-separated sites: sim:i80, sim:us101 or a data path, each optionally NAME=SPEC",
    )
    cs.add_argument("--models", type=_model_list, help="comma-separated registry names")
    cs.add_argument("--steps", type=POS_INT, default=1200)
    cs.add_argument("--n-sim", type=_range(int, 10), default=300, help="scenarios per sim site")
    cs.add_argument("--history-s", type=POS_FLOAT, default=None)
    cs.add_argument("--horizon-s", type=POS_FLOAT, default=4.0)
    cs.add_argument("--protocol", choices=["causal", "causal-ego"], default=None)
    cs.add_argument(
        "--frames",
        default="road",
        help="comma-separated input frames to compare: road, moving (speed-invariant inputs)",
    )
    cs.add_argument("--tuned", help="tuned.json of `arnp study`: each model's chosen settings")
    cs.add_argument("--samples", type=POS_INT, default=16)
    cs.add_argument("--threads", type=POS_INT, default=None)
    cs.add_argument("--seed", type=int, default=0)
    cs.add_argument("--quiet", action="store_true")
    cs.set_defaults(func=cmd_cross_site)

    ev = sub.add_parser("evaluate", help="evaluate trained runs on any data set")
    ev.add_argument("--runs", nargs="+", required=True)
    ev.add_argument("--data", required=True)
    ev.add_argument("--out", required=True)
    ev.add_argument("--split", default="test", help="split to evaluate ('all' for every one)")
    ev.add_argument("--samples", type=POS_INT, default=32)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps")
    ev.set_defaults(func=cmd_evaluate)

    pr = sub.add_parser("predict", help="predict with a trained run")
    pr.add_argument("--run", required=True)
    pr.add_argument("--data", help="data set (default: the run's own data, test split)")
    pr.add_argument("--split", default="test", help="split to predict ('all' for every scenario)")
    pr.add_argument("--out", required=True, help="Parquet file of predictions")
    pr.add_argument("--samples", type=POS_INT, default=64)
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps")
    pr.set_defaults(func=cmd_predict)
    return p


def _load_data(path, seed: int, n_sim: int, split_seed: int | None = None):
    """A data set with a train/val/test split (assigned by scenario if it has none)."""
    from .data import load_any, simulate

    if path:
        sset = load_any(path)
    else:
        sset = simulate(n_scenarios=n_sim, seed=seed, progress=True)
    if not set(sset.scenarios["split"]) >= {"train", "val"}:
        sset = sset.with_split(seed=seed if split_seed is None else split_seed)
    return sset


def cmd_train(a) -> int:
    import torch

    from arnp_pyro.data import TaskConfig, TaskSet
    from arnp_pyro.inference import FitConfig, fit
    from arnp_pyro.models import build

    torch.set_num_threads(a.threads or torch.get_num_threads())
    sset = _load_data(a.data, a.seed, a.sim_scenarios)
    tc = TaskConfig(protocol=a.protocol)
    train, val = TaskSet(sset.split("train"), tc), TaskSet(sset.split("val"), tc)
    overrides = a.model_config or {}
    model = build(a.model, overrides, seed=a.seed).to(a.device)  # fit follows the model
    cfg = FitConfig(
        steps=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        elbo=a.elbo,
        num_particles=a.particles,
        kl_anneal_steps=a.kl_anneal_steps,
        patience=a.patience,
        seed=a.seed,
    )
    info = {
        "data": a.data or f"simulate(n_scenarios={a.sim_scenarios}, seed={a.seed})",
        "sim_scenarios": None if a.data else a.sim_scenarios,
        "seed": a.seed,
        "n_train": len(train),
        "n_val": len(val),
    }
    if a.distributed:
        from arnp_pyro.inference.distributed import fit_distributed, init_from_env

        rank, world = init_from_env()
        losses = fit_distributed(model, train, cfg, run_dir=a.out)
        if rank == 0:
            print(json.dumps({"run": a.out, "processes": world, "final_loss": losses[-1]}))
        return 0
    r = fit(
        model, train, val, cfg, run_dir=a.out, resume=a.resume, progress=not a.quiet, run_info=info
    )
    print(
        json.dumps(
            {
                "run": a.out,
                "step": r.step,
                "best_val_nll": r.best_val_nll,
                "steps_per_second": round(r.steps_per_second, 2),
                "stopped_early": r.stopped_early,
            },
            indent=2,
        )
    )
    return 0


def cmd_reproduce(a) -> int:
    from arnp_pyro.inference.reproduce import ReproduceConfig, reproduce

    kw = {}
    if a.models:
        kw["models"] = a.models
    if a.data_efficiency:
        try:
            kw["data_efficiency"] = tuple(int(n) for n in a.data_efficiency.split(","))
        except ValueError:
            raise ValueError(f"--data-efficiency {a.data_efficiency!r}: not integers") from None
    cfg = ReproduceConfig(
        quick=a.quick,
        seed=a.seed,
        data=a.data,
        steps=a.steps,
        n_scenarios=a.n_scenarios,
        protocols=tuple(a.protocols.split(",")),
        sim2real=a.sim2real,
        sim2real_n_sim=a.sim2real_n_sim,
        sim2real_steps=a.sim2real_steps,
        sim2real_model_config=a.sim2real_model_config,
        sim2real_sim_config=a.sim2real_sim_config,
        sim2real_fit_config=a.sim2real_fit_config,
        reuse=not a.no_reuse,
        threads=a.threads,
        device=a.device,
        data_efficiency_steps=a.data_efficiency_steps,
        history_s=a.history_s,
        horizon_s=a.horizon_s,
        tuned=a.tuned,
        **kw,
    )
    m = reproduce(cfg, a.out, progress=not a.quiet)
    print(Path(a.out, "report.md").read_text())
    print(f"wrote {a.out}/report.md, {a.out}/metrics.json and {a.out}/figures/ in {m['seconds']} s")
    return 0


def cmd_study(a) -> int:
    from arnp_pyro.inference.study import StudyConfig, study

    kw = {}
    if a.models:
        kw["models"] = a.models
    if a.seeds:
        try:
            kw["seeds"] = tuple(int(s) for s in a.seeds.split(","))
        except ValueError:
            raise ValueError(f"--seeds {a.seeds!r}: not integers") from None
    for name in ("trials", "trial_steps", "final_steps", "n_scenarios", "history_s"):
        if getattr(a, name) is not None:
            kw[name] = getattr(a, name)
    cfg = StudyConfig(
        data=a.data,
        protocol=a.protocol,
        budget=a.budget,
        workers=a.workers,
        seed=a.seed,
        storage=a.storage,
        **kw,
    )
    doc = study(cfg, a.out, progress=not a.quiet)
    print(Path(a.out, "study.md").read_text())
    print(f"wrote {a.out}/study.md, study.json and tuned.json in {doc['seconds']} s")
    return 0


def cmd_evaluate(a) -> int:
    from arnp_pyro.inference.reproduce import evaluate_runs

    evaluate_runs(a.runs, a.data, a.out, a.samples, a.seed, a.split, device=a.device)
    print(Path(a.out, "report.md").read_text())
    return 0


def cmd_predict(a) -> int:
    import io

    import pandas as pd

    from arnp_pyro.data import TaskSet
    from arnp_pyro.data.schema import atomic_write_bytes
    from arnp_pyro.inference import Prediction, load_run, log_likelihood, predict

    model, tc, cfg = load_run(a.run, device=a.device)
    if a.data:
        sset = _load_data(a.data, cfg.get("seed", 0), 0)
    elif cfg.get("sim_scenarios"):
        sset = _load_data(None, cfg.get("seed", 0), cfg["sim_scenarios"])  # same seed, same data
    else:
        raise SystemExit("error: --data is needed (the run was not trained on simulated data)")
    if a.split != "all":
        sset = sset.split(a.split)
    tasks = TaskSet(sset, tc)
    rows = []
    for i in range(0, len(tasks.eval_pairs), 256):
        b = tasks.batch(tasks.eval_pairs[i : i + 256])
        p = predict(model, b, a.samples, seed=a.seed + i)
        ll = log_likelihood(model, b, prediction=p).cpu()
        p = Prediction(p.samples.cpu(), p.loc.cpu(), p.scale.cpu(), p.mask.cpu())
        B, Nt = b.mask_t.shape
        for j in range(B):
            m = b.mask_t[j]
            rows.append(
                pd.DataFrame(
                    {
                        "scenario_id": b.scenario[j],
                        "t0": float(b.t0[j]),
                        "lead": b.lead[j][m].numpy(),
                        "lat_mean": p.mean[j, m, 0].numpy(),
                        "lon_mean": p.mean[j, m, 1].numpy(),
                        "lat_std": p.std[j, m, 0].numpy(),
                        "lon_std": p.std[j, m, 1].numpy(),
                        "lat_true": b.yt[j, m, 0].numpy(),
                        "lon_true": b.yt[j, m, 1].numpy(),
                        "loglik": ll[j, m].numpy(),
                    }
                )
            )
    df = pd.concat(rows, ignore_index=True)
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    atomic_write_bytes(a.out, buf.getvalue())
    print(
        f"wrote {len(df)} predictions ({len(tasks.eval_pairs)} tasks) to {a.out}; "
        f"mean NLL {-df['loglik'].mean():.3f} nats/point"
    )
    return 0


def cmd_cross_site(a) -> int:
    import torch

    from arnp_pyro.inference.cross_site import CrossSiteConfig, cross_site

    torch.set_num_threads(a.threads or max(1, min(torch.get_num_threads(), 2)))
    kw = {"models": a.models} if a.models else {}
    cfg = CrossSiteConfig(
        sites=tuple(x for x in a.sites.split(",") if x),
        steps=a.steps,
        n_sim=a.n_sim,
        history_s=a.history_s,
        horizon_s=a.horizon_s,
        protocol=a.protocol,
        frames=tuple(x for x in a.frames.split(",") if x),
        tuned=a.tuned,
        num_samples=a.samples,
        seed=a.seed,
        **kw,
    )
    doc = cross_site(cfg, a.out, progress=not a.quiet)
    print(Path(a.out, "cross_site.md").read_text())
    print(f"wrote {a.out}/cross_site.md and cross_site.json in {doc['seconds']} s")
    return 0


def main(argv=None) -> int:
    """Run a subcommand; an error is one line on stderr and exit status 2 (``--debug``: the
    traceback)."""
    from .data.schema import SchemaError
    from .inference.checkpoint import CheckpointError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (SchemaError, CheckpointError, ValueError, OSError, KeyError) as e:
        if args.debug:
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
