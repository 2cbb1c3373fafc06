"""The data commands of ``arnp``: simulate, the real-data readers, and statistics."""

from __future__ import annotations

import json
from pathlib import Path

from .options import POS_FLOAT, existing_path, in_range, json_object, real_folder


def _fitted_config(a) -> dict:
    """The settings of the simulator fitted to ``--like`` (its training split), its report
    printed (and kept for ``--out``)."""
    from dataclasses import asdict

    from arnp_pyro.data import load_any
    from arnp_pyro.data.simulator.fit import fit_simulator

    if a.regime is not None:
        raise ValueError("--regime: the fit to --like chooses the regime; leave --regime out")
    real = load_any(a.like, split_seed=a.seed)
    fit = fit_simulator(real, n_trials=a.like_trials, n_scenarios=a.like_scenarios,
                        seed=a.seed, progress=not a.quiet)  # fmt: skip
    print(f"simulator fitted to the training split of {a.like} ({fit.n_train_scenarios} "
          f"scenarios, {fit.trials} trials a group of settings); K-S distances, simulated "
          "against real, on scenarios apart from the search's:")  # fmt: skip
    print(fit.table())
    a.fit_report = fit.to_dict()
    return {k: v for k, v in asdict(fit.config).items() if k not in ("n_scenarios", "seed")}


def cmd_simulate(a) -> int:
    from arnp_pyro.data.simulator import SimConfig, simulate, simulate_to

    base = dict(n_scenarios=a.n_scenarios, seed=a.seed, noise=a.noise)
    clash = sorted(set(a.config or {}) & {*base, "regime"})
    if clash:
        raise ValueError(f"--config: set {clash} with their own options")
    if a.like:
        base.update({**_fitted_config(a), "noise": a.noise})
    else:
        base["regime"] = a.regime or "i80"
    try:
        cfg = SimConfig(**{**base, **(a.config or {})})
    except TypeError as e:
        raise ValueError(f"--config: {e}") from None
    if a.like and not a.out:
        print(json.dumps({k: v for k, v in vars(cfg).items() if k not in ("n_scenarios", "seed")}))
        return 0
    if a.out and not a.stats:  # written part by part: the memory of a part, whatever the size
        f = simulate_to(a.out, cfg, progress=not a.quiet, workers=a.workers)
        _write_fit_report(a)
        print(f"wrote {len(f)} scenarios to {a.out}")
        return 0
    sset = simulate(cfg, progress=not a.quiet, workers=a.workers)
    if a.out:
        sset.save(a.out)
        _write_fit_report(a)
        print(f"wrote {len(sset)} scenarios to {a.out}")
    if a.stats or not a.out:
        _print_stats(sset, a.real)
    return 0


def _write_fit_report(a) -> None:
    """``--out``/sim_fit.json: the fit to ``--like`` (settings and distances), where fitted."""
    from arnp_pyro.data.files import atomic_write_bytes

    if getattr(a, "fit_report", None) is not None:
        text = json.dumps({"like": str(a.like), **a.fit_report}, indent=1, default=float)
        atomic_write_bytes(Path(a.out) / "sim_fit.json", text.encode())


def _print_stats(sset, real_arg=None) -> None:
    from arnp_pyro.data.readers.kinematics import real_i80_samples
    from arnp_pyro.data.stats import (
        compare_table,
        ks_statistics,
        lane_change_samples,
        samples,
        shift_classes,
        summarise,
        velocity_noise,
    )

    sim_seqs, sim_speeds = lane_change_samples(sset)
    folder = real_folder(real_arg)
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
    noise = velocity_noise(sset)
    print(
        "ego velocities, frame to frame (sd / p99, m/s): "
        f"vx {noise['dvx_sd']:.3f} / {noise['dvx_p99']:.3f}, "
        f"vy {noise['dvy_sd']:.3f} / {noise['dvy_p99']:.3f}; against the positions' backward "
        f"differences (RMS): vx {noise['vx_vs_dx_rms']:.3f}, vy {noise['vy_vs_dy_rms']:.3f}"
    )


def _print_cv_deviation(sset, folder) -> None:
    """The 3 s lateral deviation from constant velocity by phase, how much of it the history
    predicts, and how changes go on after their crossing, beside the real I-80 sequences' (the
    same stretch of forecast times). A set not read from kinematics files is also shown as
    their reader sees it (real extents, t = 0 at the half-shift instant), the like-for-like
    comparison of the by-phase figures."""
    from arnp_pyro.data.readers.kinematics import read_kinematics_folder, through_kinematics_reader
    from arnp_pyro.data.stats import (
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
    from arnp_pyro.data.readers.ngsim import extract_ngsim

    lanes = tuple(int(x) for x in a.main_lanes.split(",")) if a.main_lanes else None
    counts, rep = extract_ngsim(
        a.input,
        a.out,
        site=a.site,
        main_lanes=lanes,
        keeps_per_change=None if a.keeps_per_change < 0 else a.keeps_per_change,
        seed=a.seed,
        progress=not a.quiet,
        block_s=a.block_s,
        gap_s=a.gap_s,
    )
    print(json.dumps(rep.as_dict(), indent=2))
    print(f"wrote {sum(counts.values())} scenarios {counts} to {a.out}")
    return 0


def cmd_import_mat(a) -> int:
    from arnp_pyro.data.readers.lcmat import read_lc_mat

    sset = read_lc_mat(a.input, crossing_index=a.crossing_index, lateral_sign=a.lateral_sign)
    sset.save(a.out)
    print(f"wrote {len(sset)} scenarios to {a.out}")
    return 0


def cmd_import_kinematics(a) -> int:
    from arnp_pyro.data import read_kinematics_csv, read_kinematics_folder

    p = Path(a.input)
    sset = read_kinematics_folder(p) if p.is_dir() else read_kinematics_csv(p)
    sset.save(a.out)
    print(f"wrote {len(sset)} ego-only scenarios to {a.out}")
    return 0


#: ``arnp import --format``: a name of the command line for each of ``detect_format``'s
IMPORT_FORMATS = {"ngsim": "ngsim", "lc-mat": "mat", "kinematics": "kinematics",
                  "commonroad": "commonroad", "highd": "highd",
                  "interaction": "interaction"}  # fmt: skip


def cmd_import(a) -> int:
    """``arnp import``: any supported format (detected, or named) into a scenario-set folder,
    with the reader's report; the folder written whole or not at all."""
    from arnp_pyro.data import detect_format, load_any

    if a.map is not None and not Path(a.map).is_file():
        raise ValueError(f"--map {a.map}: no such file")
    found = "interaction" if a.map is not None and a.format in ("auto", "interaction") else (
        detect_format(a.input))  # fmt: skip
    fmt = found if a.format == "auto" else IMPORT_FORMATS[a.format]
    if found == "scenarios":
        raise ValueError(f"--input {a.input}: already a scenario-set folder")
    if a.format != "auto" and found != fmt:
        raise ValueError(f"--input {a.input}: --format {a.format}, but it reads as {found}")
    if a.map is not None and fmt != "interaction":
        raise ValueError(f"--map {a.map}: a map is read with INTERACTION recordings only")
    if fmt == "highd":  # written part by part: a recording need not fit in memory as scenarios
        from arnp_pyro.data.readers.highd import import_highd

        counts, rep = import_highd(a.input, a.out, split_seed=a.seed)
        print(json.dumps(rep.as_dict(), indent=2))
        print(f"wrote {sum(counts.values())} scenarios {counts} ({fmt}) to {a.out}")
        return 0
    kw = {"map_path": a.map} if a.map is not None else {}
    sset = load_any(a.input, split_seed=a.seed, **kw)
    if "report" in sset.meta:
        print(json.dumps(sset.meta["report"], indent=2, default=str))
    sset.save(a.out)
    print(f"wrote {len(sset)} scenarios {sset.kind_counts()} ({fmt}) to {a.out}")
    return 0


def cmd_commonroad_import(a) -> int:
    from arnp_pyro.data.readers.commonroad import check_blocks, read_commonroad

    check_blocks(a.block_s, a.gap_s)
    lanes = tuple(int(x) for x in a.main_lanes.split(",")) if a.main_lanes else None
    noise = None
    if a.smooth == "fit":
        from arnp_pyro.data.readers.commonroad import estimate_kalman_noise

        noise = estimate_kalman_noise(a.input, seed=a.seed)
        print("kalman noise (lateral, longitudinal):", [n.as_dict() for n in noise])
    sset, rep = read_commonroad(
        a.input,
        main_lanes=lanes,
        min_track_s=a.min_track_s,
        split_seed=a.seed,
        progress=not a.quiet,
        stitch=not a.no_stitch,
        block_s=a.block_s,
        gap_s=a.gap_s,
        smooth=a.smooth is not None,
        kalman_noise=noise,
    )
    sset.save(a.out)
    print(json.dumps(rep.as_dict(), indent=2, default=str))
    print(f"wrote {len(sset)} scenarios {sset.kind_counts()} to {a.out}")
    return 0


def cmd_data_stats(a) -> int:
    from arnp_pyro.data import load_any

    _print_stats(load_any(a.data), a.real)
    return 0


def _add_blocks(p, block_s: float, gap_s: float) -> None:
    """``--block-s`` and ``--gap-s``: the split blocks of a recording's clock."""
    p.add_argument(
        "--block-s",
        type=POS_FLOAT,
        default=block_s,
        help="seconds of a recording's clock per split block (the split is by block)",
    )
    p.add_argument(
        "--gap-s",
        type=in_range(float, 0.0),
        default=gap_s,
        help="seconds between scenarios of two blocks (under half of --block-s)",
    )


def add_data_parsers(sub) -> None:
    """``simulate``, ``ngsim``, ``commonroad`` and ``stats``."""
    from arnp_pyro.data.readers.commonroad import BLOCK_S, GAP_S
    from arnp_pyro.data.readers.ngsim import NgsimOptions

    from .options import HelpFormatter as H

    s = sub.add_parser(
        "simulate", help="simulate lane-change scenarios (the built-in data)", formatter_class=H
    )
    s.add_argument(
        "--n-scenarios",
        type=in_range(int, 1, 10_000_000),
        default=200,
        help="scenarios to simulate",
    )
    s.add_argument("--seed", type=int, default=0, help="the simulator's seed")
    s.add_argument(
        "--regime", choices=["i80", "us101"], default=None, help="traffic regime (default: i80)"
    )
    s.add_argument(
        "--like",
        type=existing_path,
        help="a real data set (any readable format): fit the simulator to its training split "
        "and simulate with the fitted settings (the fit's report in --out/sim_fit.json; "
        "without --out, the fitted settings printed as JSON for --config)",
    )
    s.add_argument(
        "--like-trials", type=in_range(int, 1, 1000), default=30,
        help="search trials for each group of settings fitted to --like",
    )  # fmt: skip
    s.add_argument(
        "--like-scenarios", type=in_range(int, 10, 100_000), default=120,
        help="scenarios simulated in each search trial of --like",
    )  # fmt: skip
    s.add_argument("--noise", action="store_true", help="NGSIM-like measurement noise")
    s.add_argument("--out", help="scenario-set folder to write")
    s.add_argument(
        "--stats", action="store_true", help="print statistics beside the real I-80 ones"
    )
    s.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    s.add_argument(
        "--config",
        type=json_object,
        default=None,
        help="JSON object of further SimConfig settings, e.g. '{\"p_abort\": 0.0}'",
    )
    s.add_argument(
        "--workers", type=in_range(int, 1, 1024), default=1,
        help="processes simulating shares of the scenarios (the same set for any count)",
    )  # fmt: skip
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)

    n = sub.add_parser("ngsim", help="real-data readers")
    nsub = n.add_subparsers(dest="ngsim_command", required=True)
    e = nsub.add_parser(
        "extract",
        formatter_class=H,
        help="lane changes and lane keeping from a raw NGSIM trajectory file",
    )
    e.add_argument("--input", required=True, help="raw NGSIM trajectory file")
    e.add_argument("--out", required=True, help="scenario-set folder to write")
    e.add_argument("--site", choices=["i80", "us101", "default"], help="site (default: guessed)")
    e.add_argument("--main-lanes", help="comma-separated main lane ids, e.g. 1,2,3,4,5")
    e.add_argument(
        "--keeps-per-change",
        type=float,
        default=1.0,
        help="lane-keeping windows kept per lane change (negative: keep them all)",
    )
    e.add_argument("--seed", type=int, default=0, help="draws the lane-keeping windows kept")
    _add_blocks(e, NgsimOptions.block_s, NgsimOptions.gap_s)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_ngsim_extract)
    m = nsub.add_parser("import-mat", help="an LC_NGSIM .mat scenario file", formatter_class=H)
    m.add_argument("--input", required=True, help="the .mat file")
    m.add_argument("--out", required=True, help="scenario-set folder to write")
    m.add_argument("--crossing-index", type=int, default=100, help="frame of the crossing")
    m.add_argument("--lateral-sign", type=float, default=1.0, help="sign of the lateral axis")
    m.set_defaults(func=cmd_import_mat)
    k = nsub.add_parser("import-kinematics", help="ego-kinematics CSV file or folder")
    k.add_argument("--input", required=True, help="a CSV file or a folder of them")
    k.add_argument("--out", required=True, help="scenario-set folder to write")
    k.set_defaults(func=cmd_import_kinematics)

    c = sub.add_parser("commonroad", help="CommonRoad scenario files (XML)")
    csub = c.add_subparsers(dest="commonroad_command", required=True)
    ci = csub.add_parser(
        "import",
        formatter_class=H,
        help="every vehicle of CommonRoad files as an ego, with its neighbours",
    )
    ci.add_argument("--input", required=True, help="a CommonRoad XML file or a folder of them")
    ci.add_argument("--out", required=True, help="scenario-set folder to write")
    ci.add_argument("--main-lanes", help="comma-separated main lane numbers (default by site)")
    ci.add_argument(
        "--min-track-s", type=POS_FLOAT, default=6.0, help="shortest piece of a track kept (s)"
    )
    ci.add_argument("--seed", type=int, default=0, help="split seed (train/val/test by block)")
    ci.add_argument(
        "--no-stitch",
        action="store_true",
        help="read each file alone (default: consecutive windows of a recording are "
        "joined by vehicle id)",
    )
    _add_blocks(ci, BLOCK_S, GAP_S)
    ci.add_argument(
        "--smooth",
        choices=("mona", "fit"),
        help="positions and velocities from a causal Kalman filter of the recorded states, "
        "its noise fitted to MONA (mona) or to these files (fit); default: as recorded",
    )
    ci.add_argument("--quiet", action="store_true", help="no progress bar")
    ci.set_defaults(func=cmd_commonroad_import)

    im = sub.add_parser(
        "import", formatter_class=H,
        help="any supported data set into a scenario-set folder (format detected)",
    )  # fmt: skip
    im.add_argument("--input", required=True, help="the data set's file or folder")
    im.add_argument("--out", required=True, help="scenario-set folder to write")
    im.add_argument("--format", choices=["auto", *IMPORT_FORMATS], default="auto",
                    help="the input's format (auto: detected from its layout)")  # fmt: skip
    im.add_argument("--seed", type=int, default=0, help="split seed where the set has none")
    im.add_argument("--map", help="the Lanelet2 map (.osm) of INTERACTION recordings found "
                    "elsewhere than ../../maps/<location>.osm")  # fmt: skip
    im.set_defaults(func=cmd_import)

    d = sub.add_parser("stats", help="lane-change statistics of any data set")
    d.add_argument("--data", required=True, help="any readable data set")
    d.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    d.set_defaults(func=cmd_data_stats)
