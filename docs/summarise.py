"""The result files of docs/results/ from a job's own output (the tables of results.md).

    python docs/summarise.py transfer OUT NAME --command "arnp transfer ..." --commit C
    python docs/summarise.py modes OUT NAME --command "python studies/manoeuvre_modes.py ..."

``transfer`` reads ``OUT/transfer.json`` (and its ``sim_fit``), ``modes`` reads
``OUT/manoeuvre_modes.json``; each writes ``docs/results/NAME.json`` (``{"source", "tables"}``,
every table with its columns, rows, command, commit, machine and date), which
``docs/render_results.py`` turns into the page's tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    info = Path("/proc/cpuinfo")
    if info.exists():
        names = [ln.split(":", 1)[1].strip() for ln in info.read_text().splitlines()
                 if ln.startswith("model name")]  # fmt: skip
        cpu = names[0] if names else cpu
    return f"{os.cpu_count()} cores, {cpu}"


def _cov(r: dict | None, level: int = 90) -> str:
    if not r:
        return ""
    lo, hi = r[f"coverage_{level}_ci95"]
    return f"{r[f'coverage_{level}']:.2f} [{lo:.2f}, {hi:.2f}]"


def _diff(p: dict | None) -> str:
    if not p:
        return ""
    lo, hi = p["ci95"]
    return f"{p['difference']:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def _n(r: dict | None) -> str:
    return f"{r['n_forecasts']} / {r['n_scenarios']}" if r else ""


def _f(x, digits: int = 2) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def transfer_tables(doc: dict) -> dict:
    """{group: table} of a transfer.json: each variant's scores at 3 s and its paired
    differences; and the simulator fit's K-S distances."""
    out = {}
    for g in ("crossing", "keep", "all"):
        rows = []
        for k, res in doc["results"].items():
            r = res.get(g)
            if r is None:
                continue
            p = doc["paired"].get(k, {})
            own = f"{k.split(':')[0]}:real"
            rows.append([k, _f(r["lateral_rmse"]), _f(r["nll_lateral"]), _cov(r), _cov(r, 50),
                         _f(r["width_90"]), _n(r), _diff(p.get("blr", {}).get(g)),
                         _diff(p.get("cv", {}).get(g)), _diff(p.get(own, {}).get(g))])  # fmt: skip
        out[g] = {
            "columns": [
                "variant",
                "lateral RMSE 3 s",
                "NLL lat 3 s",
                "cov90 [95 %]",
                "cov50 [95 %]",
                "90 % width",
                "forecasts / scenarios",
                "minus BLR",
                "minus CV",
                "minus real-only",
            ],  # fmt: skip
            "rows": rows,
        }
    fit = doc["sim_fit"]
    out["sim_fit"] = {
        "columns": ["statistic", "K-S default simulator", "K-S fitted"],
        "rows": [[k, _f(fit["ks_before"].get(k), 3), _f(v, 3)] for k, v in fit["ks_after"].items()],
    }
    return out


def modes_tables(doc: dict) -> dict:
    """The tables of a manoeuvre_modes.json: coverage where it matters, groups, intent, paired."""
    cov, groups, intent = [], [], []
    for name, m in doc["models"].items():
        for how, s in m["scores"].items():
            cr, kp = s.get("crossing"), s.get("keep")
            cov.append([name, how, _cov(cr), _cov(cr, 50), _f((cr or {}).get("nll_lateral")),
                        _n(cr), _cov(kp), _f((kp or {}).get("width_90")), _n(kp)])  # fmt: skip
            big = [g for g in m["groups"][how].values() if g["n_forecasts"] >= 100]
            inside = sum(0.85 <= g["coverage"] <= 0.95 for g in big)
            lo = min((g["coverage"] for g in big), default=None)
            hi = max((g["coverage"] for g in big), default=None)
            groups.append([name, how, f"{_f(lo)} to {_f(hi)}", f"{inside} of {len(big)}"])
        it = m["intent_3s"]
        intent.append([name, _f(it["ece_mean"], 3), *(_f(it["ece"][k], 3)
                       for k in ("left", "keep", "right")), str(it["n"])])  # fmt: skip
    paired = [[k, _diff(v)] for k, v in doc["paired_crossing_3s"].items()]
    return {
        "coverage": {
            "columns": [
                "model",
                "calibration",
                "crossing cov90 [95 %]",
                "crossing cov50",
                "crossing NLL lat",
                "crossing forecasts / scenarios",
                "keep cov90",
                "keep 90 % width",
                "keep forecasts / scenarios",
            ],  # fmt: skip
            "rows": cov,
        },
        "groups": {
            "columns": [
                "model",
                "calibration",
                "cov90 range over groups (>= 100 forecasts)",
                "groups in 0.85-0.95",
            ],  # fmt: skip
            "rows": groups,
        },
        "intent": {
            "columns": ["model", "ECE mean", "ECE left", "ECE keep", "ECE right", "forecasts"],
            "rows": intent,
        },
        "paired": {"columns": ["crossing lateral RMSE 3 s", "difference [95 %]"], "rows": paired},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["transfer", "modes"])
    p.add_argument("out", help="the job's output folder")
    p.add_argument("name", help="docs/results/NAME.json to write")
    p.add_argument("--command", required=True, help="the command that made the output")
    p.add_argument("--commit", required=True, help="the commit it ran at")
    a = p.parse_args(argv)
    src = Path(a.out) / ("transfer.json" if a.kind == "transfer" else "manoeuvre_modes.json")
    doc = json.loads(src.read_text())
    tables = transfer_tables(doc) if a.kind == "transfer" else modes_tables(doc)
    meta = {"command": a.command, "commit": a.commit, "machine": _machine(),
            "date": time.strftime("%Y-%m-%d")}  # fmt: skip
    body = {"source": f"{a.kind} output {src.name}",
            "tables": {k: {**meta, **t} for k, t in tables.items()}}  # fmt: skip
    (RESULTS / f"{a.name}.json").write_text(json.dumps(body, indent=1) + "\n")
    print(f"wrote docs/results/{a.name}.json ({', '.join(tables)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
