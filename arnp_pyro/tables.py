"""The one writer of the reports' markdown tables, and the formats of their cells.

Every report (``reproduce``, ``study``, ``cross-site``, intent, the benchmarks) builds its tables
with :func:`markdown_table` and formats its numbers with the functions here, so that a missing
value reads the same everywhere ("—") and an interval is always ``[lo, hi]``.
"""

from __future__ import annotations

import math

__all__ = [
    "markdown_table",
    "paired_table",
    "num",
    "signed",
    "mean_sd",
    "interval",
    "diff_ci",
    "coverage_ci",
]

MISSING = "—"


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def num(v, nd: int = 3) -> str:
    """``v`` with ``nd`` decimals, or "—" when there is none."""
    return MISSING if _missing(v) else f"{v:.{nd}f}"


def signed(v, nd: int = 2) -> str:
    """``v`` with its sign and ``nd`` decimals, or "—"."""
    return MISSING if _missing(v) else f"{v:+.{nd}f}"


def mean_sd(d: dict | None, nd: int = 2) -> str:
    """``mean ± sd`` of a ``{"mean", "sd"}`` summary, or "—"."""
    if not d or _missing(d.get("mean")):
        return MISSING
    return f"{d['mean']:.{nd}f} ± {d['sd']:.{nd}f}"


def interval(ci, nd: int = 2, sign: bool = False) -> str:
    """``[lo, hi]`` of an interval, or "" of none."""
    if not ci:
        return ""
    f = signed if sign else num
    return f"[{f(ci[0], nd)}, {f(ci[1], nd)}]"


def diff_ci(r: dict | None, nd: int = 2) -> str:
    """``+d [lo, hi]`` of a paired difference ``{"difference", "ci95"}``, or "—"."""
    if not r:
        return MISSING
    return f"{signed(r['difference'], nd)} {interval(r['ci95'], nd, sign=True)}"


def coverage_ci(r: dict | None, level: int = 90, nd: int = 2) -> str:
    """``c [lo, hi]`` of a coverage ``{"coverage_90", "coverage_90_ci95"}`` (``level`` 90 or
    50), or "—"."""
    if not r:
        return MISSING
    return f"{num(r[f'coverage_{level}'], nd)} {interval(r[f'coverage_{level}_ci95'], nd)}"


def markdown_table(header, rows) -> list[str]:
    """The lines of a markdown table: ``header`` a sequence of column titles, ``rows`` of
    cells (each cell already text, or a value shown with ``str``)."""
    header = [str(h) for h in header]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [str(c) for c in row]
        if len(cells) != len(header):
            raise ValueError(f"a row of {len(cells)} cells under {len(header)} columns: {cells}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def paired_table(pb: dict, difference: str = "difference") -> list[str]:
    """The lines of a table of paired comparisons by horizon: ``{h: {"against", "difference",
    "ci95", "n_scenarios"}}``, as :func:`arnp_pyro.inference.compare.paired_bootstrap` gives."""
    rows = [
        [f"{h} s", v["against"], signed(v["difference"]), interval(v["ci95"], sign=True),
         v["n_scenarios"]]
        for h, v in pb.items()
    ]  # fmt: skip
    return markdown_table(("horizon", "against", difference, "95 % interval", "scenarios"), rows)
