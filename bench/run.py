"""``make bench``: speed and memory of the main operations, written as JSON and markdown.

Measures, on this machine with ``torch.set_num_threads(--threads)``: simulator scenarios/s,
SVI steps/s of every trainable model (batch 16, paper protocol), Predictive forecasts/s
(32 samples), and the peak resident memory of the process.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import time
from pathlib import Path

import torch

from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit, predict
from arnp_pyro.models import REGISTRY, build


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": a.threads,
            "processor": platform.processor() or platform.machine(),
        },
        "command": f"python bench/run.py --threads {a.threads} --steps {a.steps}",
    }
    t = time.time()
    sset = simulate(n_scenarios=60, seed=a.seed).with_split(seed=a.seed)
    res["simulator_scenarios_per_s"] = round(60 / (time.time() - t), 2)
    tc = TaskConfig()
    tr, va, te = (TaskSet(sset.split(s), tc) for s in ("train", "val", "test"))
    batch = te.batch(te.eval_pairs[:256])
    res["models"] = {}
    for name in sorted(REGISTRY):
        m = build(name, seed=a.seed)
        cfg = FitConfig(
            steps=a.steps,
            batch_size=16,
            val_every=10**9,
            log_every=10**9,
            checkpoint_every=10**9,
            seed=a.seed,
        )
        t = time.time()
        r = fit(m, tr, None, cfg, progress=False)
        fit_s = time.time() - t
        predict(m, batch, 32, seed=0)  # warm-up
        t = time.time()
        predict(m, batch, 32, seed=0)
        pred_s = time.time() - t
        res["models"][name] = {
            "svi_steps_per_s": round(r.steps_per_second, 2) if m.trainable else None,
            "fit_seconds": round(fit_s, 2),
            "forecasts_per_s_32_samples": round(len(batch.scenario) / pred_s, 1),
            "parameters": sum(p.numel() for p in m.parameters()),
        }
    res["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    (out / "bench.json").write_text(json.dumps(res, indent=2))
    lines = [
        "# arnp-pyro benchmarks",
        "",
        f"Command: `{res['command']}`; {res['machine']}",
        "",
        f"Simulator: {res['simulator_scenarios_per_s']} scenarios/s",
        "",
        "| model | parameters | SVI steps/s (batch 16) | fit s | forecasts/s (32 samples) |",
        "|---|---|---|---|---|",
    ]
    for n, r in res["models"].items():
        lines.append(
            f"| {n} | {r['parameters']} | {r['svi_steps_per_s']} | {r['fit_seconds']} "
            f"| {r['forecasts_per_s_32_samples']} |"
        )
    lines += ["", f"Peak resident memory: {res['peak_rss_mb']} MB", ""]
    (out / "bench.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
