"""The result files of docs/results/ from a job's own output (the tables of results.md).

    python docs/summarise.py transfer OUT NAME --command "arnp transfer ..." --commit C
    python docs/summarise.py modes OUT NAME --command "python studies/manoeuvre_modes.py ..."
    python docs/summarise.py bench OUT NAME --command "python bench/run.py ..." --commit C
    python docs/summarise.py step OUT NAME --command "python bench/gp_step_time.py ..." --commit C

``transfer`` reads ``OUT/transfer.json`` (and its ``sim_fit``), ``modes`` reads
``OUT/manoeuvre_modes.json``, ``bench`` and ``step`` the ``bench.json`` and ``gp_step_time.json``
of ``make bench``; each writes ``docs/results/NAME.json`` (``{"source", "tables"}``,
every table with its columns, rows, command, commit, machine and date), which
``docs/render_results.py`` turns into the page's tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from arnp_pyro.experiments.transfer import curve_table, paired_refs, real_size
from arnp_pyro.tables import coverage_ci, diff_ci

RESULTS = Path(__file__).resolve().parent / "results"


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    info = Path("/proc/cpuinfo")
    if info.exists():
        names = [ln.split(":", 1)[1].strip() for ln in info.read_text().splitlines()
                 if ln.startswith("model name")]  # fmt: skip
        cpu = names[0] if names else cpu
    return f"{os.cpu_count()} cores, {cpu}"


def _n(r: dict | None) -> str:
    return f"{r['n_forecasts']} / {r['n_scenarios']}" if r else ""


def _f(x, digits: int = 2) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def transfer_tables(doc: dict) -> dict:
    """The tables of a transfer.json: ``summary`` (each variant on the crossings, with its
    paired differences, and its coverage of the keeps) and ``sim_fit`` (the simulator's fit)."""
    rows, every = [], []
    for k, res in doc["results"].items():
        if real_size(k.partition(":")[2] or k) is not None:
            continue  # a learning curve's variant: in the curve table
        cr, kp, al = res.get("crossing"), res.get("keep"), res.get("all")
        p = doc["paired"].get(k, {})
        refs = paired_refs(k)  # a floor's third None: no real-only run; the fourth the base
        diffs = [[diff_ci(p.get(ref, {}).get(g)) for ref in refs] for g in ("crossing", "all")]
        rows.append([k, _f((cr or {}).get("lateral_rmse")), *diffs[0],
                     _f((cr or {}).get("nll_lateral")), coverage_ci(cr), coverage_ci(kp),
                     _f((kp or {}).get("width_90"))])  # fmt: skip
        every.append([k, _f((al or {}).get("lateral_rmse")), *diffs[1],
                      _f((al or {}).get("nll_lateral")), coverage_ci(al),
                      coverage_ci(kp)])  # fmt: skip
    first = next(iter(doc["results"].values()))  # every variant scores the same forecasts
    cr0, kp0, al0 = first.get("crossing"), first.get("keep"), first.get("all")
    fit = doc["sim_fit"]
    return {
        "summary": {
            "columns": [
                "variant",
                "crossing lateral RMSE 3 s",
                "minus BLR",
                "minus CV",
                "minus real-only",
                "minus the model it varies",
                "crossing NLL lat",
                "crossing cov90",
                "keep cov90",
                "keep 90 % width",
            ],  # fmt: skip
            "rows": rows,
            "note": f"crossings: {_n(cr0)} forecasts / scenarios; keeps: {_n(kp0)}",
        },
        "summary_all": {
            "columns": [
                "variant",
                "all lateral RMSE 3 s",
                "minus BLR",
                "minus CV",
                "minus real-only",
                "minus the model it varies",
                "all NLL lat",
                "all cov90",
                "keep cov90",
            ],  # fmt: skip
            "rows": every,
            "note": f"all: {_n(al0)} forecasts / scenarios",
        },
        **(
            {
                "curve": {
                    **dict(zip(("columns", "rows"), curve_table(doc), strict=True)),
                    "note": f"crossings: {_n(cr0)} forecasts / scenarios; all: {_n(al0)}",
                }
            }
            if doc["config"].get("real_sizes")
            else {}
        ),
        "sim_fit": {
            "columns": ["statistic", "K-S default simulator", "K-S fitted"],
            "rows": [
                [k, _f(fit["ks_before"].get(k), 3), _f(v, 3)] for k, v in fit["ks_after"].items()
            ],  # fmt: skip
        },
    }


def modes_tables(doc: dict) -> dict:
    """The tables of a manoeuvre_modes.json: ``coverage`` (each model and calibration on the
    crossings, the keeps and the groups known at t0, with the intent ECE) and ``paired``."""
    rows = []
    for name, m in doc["models"].items():
        for how, s in m["scores"].items():
            cr, kp = s.get("crossing"), s.get("keep")
            big = [g for g in m["groups"][how].values() if g["n_forecasts"] >= 100]
            inside = sum(0.85 <= g["coverage"] <= 0.95 for g in big)
            lo = min((g["coverage"] for g in big), default=None)
            hi = max((g["coverage"] for g in big), default=None)
            ece = _f(m["intent_3s"]["ece_mean"], 3) if how == "none" else ""
            span = f"{_f(lo)}-{_f(hi)} ({inside} of {len(big)})"
            rows.append([name, how, coverage_ci(cr), _f((cr or {}).get("nll_lateral")),
                         coverage_ci(kp), _f((kp or {}).get("width_90")), span, ece])  # fmt: skip
    first = next(iter(doc["models"].values()))["scores"]["none"]
    paired = [[k, diff_ci(v)] for k, v in doc["paired_crossing_3s"].items()]
    return {
        "coverage": {
            "columns": [
                "model",
                "calibration",
                "crossing cov90",
                "crossing NLL lat",
                "keep cov90",
                "keep 90 % width",
                "groups at t0: cov90 range (in 0.85-0.95)",
                "intent ECE 3 s",
            ],  # fmt: skip
            "rows": rows,
            "note": f"crossings: {_n(first.get('crossing'))} forecasts / scenarios; keeps: "
            f"{_n(first.get('keep'))}",
        },
        "paired": {"columns": ["crossing lateral RMSE 3 s", "difference [95 %]"], "rows": paired},
    }


BENCH = Path(__file__).resolve().parents[1] / "bench"


def bench_tables(doc: dict) -> dict:
    """The table of a ``make bench`` bench.json: ``targets`` (each measured target, the goal,
    met or not; :func:`bench/run.py target_rows`)."""
    sys.path.insert(0, str(BENCH))
    from run import target_rows  # bench/run.py

    return {"targets": {"columns": ["target", "measured", "goal", ""], "rows": target_rows(doc)}}


def step_tables(doc: dict) -> dict:
    """The tables of a gp_step_time.json: ``step`` (ms per step of each variant, median and
    range over the interleaved blocks) and ``ratio`` (ours over the reference at its default,
    block by block, against issue 55's goals): the bench's own ratios and goals
    (``bench/gp_step_time.py`` RATIOS and GOALS, ``bench/steps.py`` block_ratios)."""
    from statistics import median

    sys.path.insert(0, str(BENCH))
    from gp_step_time import GOALS, RATIOS
    from steps import block_ratios

    ms = doc["ms"]
    rows = [[v, _f(median(x), 1), f"{min(x):.1f}-{max(x):.1f}"] for v, x in ms.items()]
    ratios = []
    for ours, ref in RATIOS:
        if ours.startswith("residual+ml") and ours in ms and ref in ms:  # the default objective
            r = block_ratios(ms[ours], ms[ref])
            goal = GOALS.get((ours, ref))
            met = "" if goal is None else ("met" if r["median"] <= goal else "not met")
            ratios.append([f"{ours} / {ref}", _f(r["median"]), f"{r['min']:.2f}-{r['max']:.2f}",
                           "" if goal is None else f"<= {goal}", met])  # fmt: skip
    rounds = len(next(iter(ms.values())))
    note = f"{doc['threads']} thread, {rounds} rounds of {doc['block']} steps each variant" + (
        f"; compilation {doc['compile_s']} s" if doc.get("compile_s") else "")  # fmt: skip
    return {
        "step": {"columns": ["variant", "ms per step (median)", "range over blocks"],
                 "rows": rows, "note": note},
        "ratio": {"columns": ["step", "median ratio", "range", "goal", ""], "rows": ratios,
                  "note": note},
    }  # fmt: skip


KINDS = {
    "transfer": ("transfer.json", transfer_tables),
    "modes": ("manoeuvre_modes.json", modes_tables),
    "bench": ("bench.json", bench_tables),
    "step": ("gp_step_time.json", step_tables),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=list(KINDS))
    p.add_argument("out", help="the job's output folder")
    p.add_argument("name", help="docs/results/NAME.json to write")
    p.add_argument("--command", required=True, help="the command that made the output")
    p.add_argument("--commit", required=True, help="the commit it ran at")
    a = p.parse_args(argv)
    name, make = KINDS[a.kind]
    src = Path(a.out) / name
    doc = json.loads(src.read_text())
    tables = make(doc)
    meta = {"command": a.command, "commit": a.commit, "machine": _machine(),
            "date": time.strftime("%Y-%m-%d")}  # fmt: skip
    body = {"source": f"{a.kind} output {src.name}",
            "tables": {k: {**meta, **t} for k, t in tables.items()}}  # fmt: skip
    (RESULTS / f"{a.name}.json").write_text(json.dumps(body, indent=1) + "\n")
    print(f"wrote docs/results/{a.name}.json ({', '.join(tables)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
