"""docs/results.md and docs/performance.md from their templates and the result files beside
them (``make docs``).

A template, ``docs/results/PAGE.md.in``, is the page's prose; each line of the form
``{{table FILE KEY}}`` becomes the table ``KEY`` of ``docs/results/FILE.json`` followed by the
line naming its command, commit, machine and date, and each ``{{gp_bench FILE ...}}`` becomes
the GP benchmark's table computed from the bench's own output files (``bench/gp_regression.py``
writes them). ``tests/test_results_page.py`` fails when the page and its files disagree.

    python docs/render_results.py           # write the pages
    python docs/render_results.py --check   # exit 1 if a page is not what it renders
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from arnp_pyro.tables import markdown_table, num

DOCS = Path(__file__).resolve().parent
RESULTS = DOCS / "results"
PAGES = ("results", "performance")  # docs/results/NAME.md.in renders docs/NAME.md
DIRECTIVE = re.compile(r"^\{\{(\w+) ([^}]+)\}\}$")
KERNEL_NAMES = {"rbf": "RBF", "matern52": "Matérn-5/2", "periodic": "periodic"}


def provenance(meta: dict) -> str:
    note = f" · {meta['note']}" if meta.get("note") else ""
    return (f"<sub>Command: `{meta['command']}` · commit {meta['commit']} · "
            f"machine: {meta['machine']} · {meta['date']}{note}</sub>")  # fmt: skip


def table_block(results: Path, file: str, key: str) -> list[str]:
    path = results / f"{file}.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no such result file (named by {{{{table {file} {key}}}}})")
    tables = json.loads(path.read_text())["tables"]
    if key not in tables:
        raise SystemExit(f"{path}: no table {key!r} (it has {', '.join(tables)})")
    t = tables[key]
    return [*markdown_table(t["columns"], t["rows"]), "", provenance(t)]


def gp_bench_block(results: Path, files: list[str]) -> list[str]:
    """Target log-likelihood per point, a row per model and seed, a column per kernel, from the
    bench's own JSON files; the exact GP (the ceiling) of each seed's tasks last."""
    runs = [json.loads((results / f).read_text()) for f in files]
    kernels = list(next(iter(runs[0]["results"].values()))["kernels"])
    rows, ceiling = [], []
    for run in runs:
        seed = run["meta"]["seed"]
        for name, r in run["results"].items():
            lls = [num(r["kernels"][k]["model"]["target_ll"]) for k in kernels]
            rows.append([f"{name}, seed {seed}", *lls])
        first = next(iter(run["results"].values()))
        ceiling.append([num(first["kernels"][k]["exact_gp"]["target_ll"]) for k in kernels])
    per_seed = [" / ".join(c[i] for c in ceiling) for i in range(len(kernels))]
    rows.append(["exact GP posterior (ceiling), per seed", *per_seed])
    header = ["target log-likelihood per point", *(KERNEL_NAMES.get(k, k) for k in kernels)]
    out = [*markdown_table(header, rows)]
    for run in runs:
        out.extend(["", provenance(run["meta"])])
    return out


def render(template: str, results: Path = RESULTS) -> str:
    lines = []
    for line in template.splitlines():
        m = DIRECTIVE.match(line.strip())
        if not m:
            lines.append(line)
            continue
        kind, args = m.group(1), m.group(2).split()
        if kind == "table" and len(args) == 2:
            lines.extend(table_block(results, *args))
        elif kind == "gp_bench" and args:
            lines.extend(gp_bench_block(results, args))
        else:
            raise SystemExit(f"template: unknown directive {line.strip()!r}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="compare, do not write")
    a = ap.parse_args(argv)
    stale = []
    for name in PAGES:
        page, text = DOCS / f"{name}.md", render((RESULTS / f"{name}.md.in").read_text())
        if not a.check:
            page.write_text(text)
        elif not page.exists() or page.read_text() != text:
            stale.append(page)
    for page in stale:
        print(f"{page} is not what its files render: run make docs", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
