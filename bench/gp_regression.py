"""The NP family on the standard 1-D GP regression benchmark (``make bench-np [BNP=DIR]``).

Trains each model on RBF tasks and writes, per kernel (RBF, Matérn-5/2, periodic), the context
and target log-likelihood per point beside the exact GP posterior (the ceiling) and the GP prior,
and the milliseconds per SVI step, to ``OUT/gp_regression.json`` and ``OUT/gp_regression.md``.
With ``--reference DIR`` (the ``regression/`` folder of a local checkout of the bnp code base)
the reference ANP is trained and scored in the same run, on the same training seed and the same
evaluation tasks (``bench/reference.py``), and its row joins the table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch
from reference import (  # noqa: E402
    REFERENCE_TRAIN_SAMPLES,
    evaluate_reference,
    load_reference,
    train_reference,
)
from run import machine  # noqa: E402

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.data.gp import KERNELS
from arnp_pyro.experiments.gp_bench import GPBenchConfig, gp_bench
from arnp_pyro.inference.svi import OBJECTIVES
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


def run_meta(a, argv) -> dict:
    """What docs/results names beside a table: the command, commit, machine and date."""
    m = machine(a.threads)
    try:
        git = ["git", "describe", "--always", "--dirty"]
        here = Path(__file__).parent
        done = subprocess.run(git, capture_output=True, text=True, cwd=here, timeout=10)
        commit = done.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    args = sys.argv[1:] if argv is None else argv
    return {
        "command": " ".join(["python bench/gp_regression.py", *args]),
        "seed": a.seed,
        "commit": commit or "unknown",
        "machine": f"{m['processor']} ({m['simd']}), {m['cpus']} cores, {a.threads} thread(s)",
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        **m,
    }


def reference_results(a, ours: dict) -> dict:
    """The reference ANP trained by its own loop and scored on the evaluation tasks of ``ours``
    (the same seeds: the exact GP and the GP prior are the same numbers)."""
    anp_cls = load_reference(a.reference)
    torch.set_num_threads(a.threads)
    model, train = train_reference(anp_cls, a.steps, seed=a.seed, progress=True)
    cfg = ours["config"]
    kernels = {
        k: {
            "model": evaluate_reference(model, k, cfg["eval_batches"], cfg["eval_samples"], a.seed),
            "exact_gp": v["exact_gp"],
            "gp_prior": v["gp_prior"],
        }
        for k, v in ours["kernels"].items()
    }
    return {"config": {"reference": a.reference, "steps": a.steps, "seed": a.seed,
                       "train_num_samples": REFERENCE_TRAIN_SAMPLES},
            "training": train, "kernels": kernels}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--models", default="anp", help="comma-separated NP-family registry names")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument(
        "--eval-batches",
        type=int,
        default=GPBenchConfig.eval_batches,
        help="batches of 16 evaluation tasks a kernel (the reference's too)",
    )
    ap.add_argument("--kernels", default=",".join(KERNELS), help="comma-separated kernels")
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument(
        "--objective",
        "--elbo",
        dest="objective",
        default=GPBenchConfig.objective,
        choices=sorted(OBJECTIVES),
        help="the training objective (--elbo: its old name); default: %(default)s",
    )
    ap.add_argument("--particles", type=int, default=GPBenchConfig.num_particles)
    ap.add_argument(
        "--model-config",
        default="{}",
        help="JSON object merged over the model settings, e.g. '{\"hidden\": [128, 128, 128]}'",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reference", help="bnp's regression/ folder: train and score its ANP too")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        overrides = json.loads(a.model_config)
    except json.JSONDecodeError as e:
        ap.error(f"--model-config is not JSON: {e}")
    if not isinstance(overrides, dict):
        ap.error("--model-config must be a JSON object")
    kernels = tuple(a.kernels.split(","))
    if not set(kernels) <= set(KERNELS):
        ap.error(f"--kernels: each of {', '.join(KERNELS)}, got {a.kernels!r}")
    results = {}
    for name in a.models.split(","):
        cfg = GPBenchConfig(
            model=name,
            steps=a.steps,
            eval_batches=a.eval_batches,
            kernels=kernels,
            eval_samples=a.samples,
            objective=a.objective,
            num_particles=a.particles,
            threads=a.threads,
            seed=a.seed,
        )
        if name != "anp":
            cfg.model_config = {}
        cfg.model_config = {**cfg.model_config, **overrides}
        results[name] = gp_bench(cfg, progress=True)
    if a.reference:
        results["reference anp (bnp)"] = reference_results(a, results[name])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out / "gp_regression.json",
        json.dumps({"meta": run_meta(a, argv), "results": results}, indent=1).encode(),
    )
    atomic_write_bytes(out / "gp_regression.md", (_table(results) + "\n").encode())
    print(_table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
