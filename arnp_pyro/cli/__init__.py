"""The ``arnp`` command line: argument parsing only; the work is done by the library.

``arnp --help`` lists the commands, ``arnp COMMAND --help`` their options with defaults; the
job options are generated from the settings dataclasses (:mod:`arnp_pyro.cli.options`). Any
argument or input error is one line on stderr and exit status 2 (``--debug``: the traceback).
"""

from __future__ import annotations

import argparse
import sys

from arnp_pyro import __version__

from .data_commands import add_data_parsers
from .job_commands import add_job_parsers
from .options import HelpFormatter, check_out

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="arnp",
        description="Probabilistic lane-change forecasts (ARNP in Pyro) against baselines.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"arnp-pyro {__version__}")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)
    add_data_parsers(sub)
    add_job_parsers(sub)
    _debug_anywhere(sub)
    return p


def _debug_anywhere(sub) -> None:
    """``--debug`` after the subcommand too (``arnp train ... --debug``), in every subcommand
    and sub-subcommand; left out, it keeps the value given before the subcommand."""
    for parser in sub.choices.values():
        nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for n in nested:
                _debug_anywhere(n)
            continue
        parser.add_argument(
            "--debug",
            action="store_true",
            default=argparse.SUPPRESS,
            help="show the traceback of an error",
        )


def main(argv=None) -> int:
    """Run a subcommand; an error is one line on stderr and exit status 2 (``--debug``: the
    traceback)."""
    from arnp_pyro.data.schema import SchemaError
    from arnp_pyro.inference.checkpoint import CheckpointError

    args = build_parser().parse_args(argv)
    try:
        if getattr(args, "out", None) is not None:  # before any work: the output's place
            check_out(args.out, "--out", "file" if args.command == "predict" else "folder")
        return int(args.func(args) or 0)
    except (SchemaError, CheckpointError, ValueError, OSError, KeyError) as e:
        if args.debug:
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
