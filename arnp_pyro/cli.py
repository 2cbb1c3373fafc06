"""The ``arnp`` command line: argument parsing only; the work is done by the library."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]

DEFAULT_REAL = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "ngsim_i80_lane_change_kinematics"
)


def _real_folder(arg: str | None) -> Path | None:
    for cand in ([Path(arg)] if arg else []) + [
        DEFAULT_REAL,
        Path("../shared/data/ngsim_i80_lane_change_kinematics"),
    ]:
        if cand.exists():
            return cand
    return None


def cmd_simulate(a) -> int:
    from .data.simulator import SimConfig, simulate

    cfg = SimConfig(n_scenarios=a.n_scenarios, seed=a.seed, regime=a.regime, noise=a.noise)
    sset = simulate(cfg, progress=not a.quiet)
    if a.out:
        sset.save(a.out)
        print(f"wrote {len(sset)} scenarios to {a.out}")
    if a.stats or not a.out:
        _print_stats(sset, a.real)
    return 0


def _print_stats(sset, real_arg=None) -> None:
    from .data.kinematics import real_i80_stats
    from .data.stats import compare_table, summarise

    e = sset.frames[sset.frames["role"] == "ego"]
    seqs = []
    for _, g in e.groupby("scenario_id", sort=False):
        tt = g["t"].to_numpy()
        seqs.append(g["vx"].to_numpy()[(tt >= -5.0) & (tt <= 5.0)])
    sim = summarise(seqs, e["vy"].to_numpy())
    folder = _real_folder(real_arg)
    real = real_i80_stats(folder) if folder else None
    print(compare_table(sim, real))
    if real is None:
        print("(real I-80 statistics not shown: ../shared/data not found; pass --real FOLDER)")
    print(f"directions: {sset.scenarios['direction'].value_counts().to_dict()}")
    nb = sset.frames[sset.frames["role"] != "ego"]
    print(
        "neighbour presence (fraction of frames): "
        + json.dumps(
            {
                k: round(float(v), 3)
                for k, v in nb.groupby("role", observed=True)["present"].mean().items()
            }
        )
    )


def cmd_ngsim_extract(a) -> int:
    from .data.ngsim import read_ngsim

    lanes = tuple(int(x) for x in a.main_lanes.split(",")) if a.main_lanes else None
    sset, rep = read_ngsim(a.input, site=a.site, main_lanes=lanes, progress=not a.quiet)
    sset.save(a.out)
    print(json.dumps(rep.as_dict(), indent=2))
    print(f"wrote {len(sset)} lane-change scenarios to {a.out}")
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


def cmd_data_stats(a) -> int:
    from .data import load_any

    _print_stats(load_any(a.data), a.real)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="arnp", description=__doc__.split("\n")[0] if __doc__ else "")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate lane-change scenarios (the built-in data)")
    s.add_argument("--n-scenarios", type=int, default=200)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--regime", choices=["i80", "us101"], default="i80")
    s.add_argument("--noise", action="store_true", help="NGSIM-like measurement noise")
    s.add_argument("--out", help="scenario-set folder to write")
    s.add_argument(
        "--stats", action="store_true", help="print statistics beside the real I-80 ones"
    )
    s.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    n = sub.add_parser("ngsim", help="real-data readers")
    nsub = n.add_subparsers(dest="ngsim_command", required=True)
    e = nsub.add_parser("extract", help="lane changes from a raw NGSIM trajectory file")
    e.add_argument("--input", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--site", choices=["i80", "us101", "default"])
    e.add_argument("--main-lanes", help="comma-separated main lane ids, e.g. 1,2,3,4,5")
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

    d = sub.add_parser("stats", help="lane-change statistics of any data set")
    d.add_argument("--data", required=True)
    d.add_argument("--real", help="folder of the real I-80 kinematics CSVs")
    d.set_defaults(func=cmd_data_stats)

    _add_model_commands(sub)
    return p


def _add_model_commands(sub) -> None:
    """Training / prediction / evaluation commands (registered when their modules exist)."""
    try:
        from . import cli_models
    except ImportError:  # pragma: no cover - during bootstrapping only
        return
    cli_models.register(sub)


def main(argv=None) -> int:
    from .data.schema import SchemaError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SchemaError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
