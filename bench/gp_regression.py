"""The NP family on the standard 1-D GP regression benchmark (``make bench``; issue: NP core).

Trains each model on RBF tasks and writes, per kernel (RBF, Matérn-5/2, periodic), the context
and target log-likelihood per point beside the exact GP posterior (the ceiling) and the GP prior,
and the milliseconds per SVI step, to ``OUT/gp_regression.json`` and ``OUT/gp_regression.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.experiments.gp_bench import GPBenchConfig, gp_bench
from arnp_pyro.tables import markdown_table, num


def _table(results: dict) -> str:
    rows = [
        [
            name,
            k,
            num(v["model"]["context_ll"]),
            num(v["model"]["target_ll"]),
            f"{num(v['exact_gp']['context_ll'])} / {num(v['exact_gp']['target_ll'])}",
            num(v["gp_prior"]["target_ll"]),
            num(r["training"]["ms_per_step"], 1),
        ]
        for name, r in results.items()
        for k, v in r["kernels"].items()
    ]
    header = ("model", "kernel", "context LL", "target LL", "exact GP ctx / tar", "GP prior tar",
              "ms/step")  # fmt: skip
    return "\n".join(markdown_table(header, rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--models", default="anp", help="comma-separated NP-family registry names")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--eval-batches", type=int, default=300)
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument(
        "--elbo", default=GPBenchConfig.elbo, choices=["trace", "meanfield", "iwae", "ml"]
    )
    ap.add_argument("--particles", type=int, default=GPBenchConfig.num_particles)
    ap.add_argument(
        "--model-config",
        default="{}",
        help="JSON object merged over the model settings, e.g. '{\"hidden\": [128, 128, 128]}'",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        overrides = json.loads(a.model_config)
    except json.JSONDecodeError as e:
        ap.error(f"--model-config is not JSON: {e}")
    if not isinstance(overrides, dict):
        ap.error("--model-config must be a JSON object")
    results = {}
    for name in a.models.split(","):
        cfg = GPBenchConfig(
            model=name,
            steps=a.steps,
            eval_batches=a.eval_batches,
            eval_samples=a.samples,
            elbo=a.elbo,
            num_particles=a.particles,
            threads=a.threads,
            seed=a.seed,
        )
        if name != "anp":
            cfg.model_config = {}
        cfg.model_config = {**cfg.model_config, **overrides}
        results[name] = gp_bench(cfg, progress=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"python": platform.python_version(), "torch": torch.__version__, "argv": argv}
    atomic_write_bytes(
        out / "gp_regression.json", json.dumps({"machine": meta, "results": results}).encode()
    )
    atomic_write_bytes(out / "gp_regression.md", (_table(results) + "\n").encode())
    print(_table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
