"""Milliseconds per training step of the ANP on 1-D GP tasks, variants timed side by side.

Interleaved blocks (each variant runs ``--block`` steps in turn, ``--repeats`` times, one thread),
so the machine's drift hits every variant alike; the median over blocks is reported. Variants:

* ``plain+svi``: the NP core before the fix (plain multi-head attention), trained as before it
  with ``pyro.infer.SVI`` and one Pyro ``Adam`` per parameter;
* ``residual+svi``: the fixed core (residual + layer-norm attention blocks), the same loop;
* ``residual+torch``: the fixed core, the benchmark's loop (``Trace_ELBO().differentiable_loss``
  and one ``torch.optim.Adam``, nothing registered with Pyro's param store, as in ``fit``);
* ``residual+iwae4+torch``: the same with the importance-weighted bound over 4 samples;
* ``residual+ml4+torch``, ``residual+ml1+torch``: the default objective (the predictive
  objective, z from the conditional prior) at the GP benchmark's 4 particles and at one, the
  benchmark's loop: issue 55's step against ``reference+iwae4`` (the reference's default);
* with ``--compile``, ``residual+ml4+compiled``: the same with the decoder's and both encoders'
  ``forward`` under ``torch.compile`` (automatic dynamic shapes; the tasks' sizes vary), its
  compilation before the timed blocks (reported apart);
* ``residual+eq5``: the fixed core's modules with eq. 5 written by hand in plain torch
  (``steps.torch_eq5_loss``, one sample), no Pyro at all: ``residual+torch`` against it is
  Pyro's share of the step, and it against ``reference+trace`` the modules' own cost.

With ``--reference DIR`` (``make bench BNP=DIR``: the ``regression/`` folder of a checkout of the
bnp code base of Lee et al., which this repository does not ship and never downloads), its
``ANP`` at its default settings is timed in the same blocks on the same batches with its own
loop (``torch.optim.Adam``, the loss of its ``forward``): ``reference+trace`` (one sample:
reconstruction and KL, like ``residual+torch``) and ``reference+iwae4`` (four samples, its GP
training default, like ``residual+iwae4+torch``).

Writes ``OUT/gp_step_time.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import pyro
import torch
from pyro.infer import SVI
from pyro.optim import Adam

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference import load_reference, reference_fields  # noqa: E402
from steps import block_ratios, interleaved_ms, torch_eq5_loss  # noqa: E402

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.data.gp import GPTaskConfig, sample_gp_batch
from arnp_pyro.experiments.gp_bench import GP_MODEL_DEFAULTS, GPBenchConfig, identity_normalizer
from arnp_pyro.inference.svi import FitConfig, PerPointELBO, guide_for, make_elbo
from arnp_pyro.models import build
from arnp_pyro.tables import markdown_table, num

VARIANTS = {
    "plain+svi": ({"attention_residual": False}, "trace", 1, "svi"),
    "residual+svi": ({}, "trace", 1, "svi"),
    "residual+torch": ({}, "trace", 1, "torch"),
    "residual+iwae4+torch": ({}, "iwae", 4, "torch"),
    "residual+ml4+torch": ({}, "ml", 4, "torch"),
    "residual+ml1+torch": ({}, "ml", 1, "torch"),
    "residual+eq5": ({}, "trace", 1, "eq5"),
}


#: the ratios printed (and tabled by ``docs/summarise.py step``): ours over theirs, block by block
RATIOS = (
    ("residual+torch", "reference+trace"),
    ("residual+iwae4+torch", "reference+iwae4"),
    ("residual+ml4+torch", "reference+iwae4"),
    ("residual+ml1+torch", "reference+iwae4"),
    ("residual+ml4+compiled", "reference+iwae4"),
    ("residual+ml4+compiled", "residual+ml4+torch"),
    ("residual+eq5", "reference+trace"),
    ("residual+torch", "residual+eq5"),
)
#: issue 55's goals: the default objective's step over the reference's at its default
GOALS = {("residual+ml4+torch", "reference+iwae4"): 0.8,
         ("residual+ml1+torch", "reference+iwae4"): 0.5}  # fmt: skip


def _stepper(overrides, objective, particles, loop, seed=0):
    cfg = GPBenchConfig()
    model = build("anp", {**GP_MODEL_DEFAULTS, **cfg.model_config, **overrides}, seed=seed)
    model.normalizer = identity_normalizer()
    model.train()
    fit_cfg = FitConfig(objective=objective, num_particles=particles)
    loss_fn = PerPointELBO(make_elbo(fit_cfg))
    guide = guide_for(model, fit_cfg)  # q(z | s_T) for eq. 5, the conditional prior for "ml"
    if loop == "compiled":
        for part in (model.decoder, model.det_encoder, model.latent_encoder):
            part.forward = torch.compile(part.forward, dynamic=None)
    gen = torch.Generator().manual_seed(seed)
    task = GPTaskConfig()
    if loop == "svi":
        store = pyro.get_param_store()
        svi = SVI(model.model, model.guide, Adam({"lr": GPBenchConfig.lr}), loss=loss_fn)

        def block(n):
            with store.scope():  # every variant is named "anp": one store each, per block
                for _ in range(n):
                    batch, _ = sample_gp_batch(task, 16, gen)
                    svi.step(batch, model.encode(batch))

        return block
    optim = torch.optim.Adam(model.parameters(), lr=GPBenchConfig.lr)
    if loop == "eq5":

        def block(n):  # the same steps without Pyro: eq. 5 by hand
            for _ in range(n):
                batch, _ = sample_gp_batch(task, 16, gen)
                optim.zero_grad(set_to_none=True)
                torch_eq5_loss(model, batch).backward()
                optim.step()

        return block

    def block(n):  # as the benchmark's training loop: nothing registered with the param store
        with pyro.get_param_store().scope(), model.unregistered():
            for _ in range(n):
                batch, _ = sample_gp_batch(task, 16, gen)
                optim.zero_grad(set_to_none=True)
                loss_fn(model.model, guide, batch, model.encode(batch)).backward()
                optim.step()

    return block


def reference_stepper(anp_cls, num_samples: int, seed=0):
    """A block of the reference's own training steps on the benchmark's batches (its batch
    fields: ``xc``, ``yc`` the context, ``x``, ``y`` every point, context first)."""
    torch.manual_seed(seed)
    model = anp_cls()
    model.train()
    optim = torch.optim.Adam(model.parameters(), lr=GPBenchConfig.lr)
    gen = torch.Generator().manual_seed(seed)
    task = GPTaskConfig()

    def block(n):
        for _ in range(n):
            b, _ = sample_gp_batch(task, 16, gen)
            optim.zero_grad(set_to_none=True)
            model(reference_fields(b), num_samples=num_samples).loss.backward()
            optim.step()

    return block


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--block", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reference", help="bnp's regression/ folder: time its ANP beside ours")
    ap.add_argument("--compile", action="store_true", help="time residual+ml4+compiled too")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    variants = {**VARIANTS, **({"residual+ml4+compiled": ({}, "ml", 4, "compiled")}
                               if a.compile else {})}  # fmt: skip
    blocks = {name: _stepper(*spec) for name, spec in variants.items()}
    compile_s = None
    if a.compile:  # compiled before the clock starts: the first steps of each shape compile
        t = time.perf_counter()
        blocks["residual+ml4+compiled"](20)
        compile_s = round(time.perf_counter() - t, 1)
        print(f"residual+ml4+compiled: 20 steps of compilation, {compile_s} s")
    if a.reference:
        anp_cls = load_reference(a.reference)
        blocks["reference+trace"] = reference_stepper(anp_cls, 1)
        blocks["reference+iwae4"] = reference_stepper(anp_cls, 4)
    med, ms = interleaved_ms(blocks, a.block, a.repeats, warmup=5)
    base = med["plain+svi"]
    rows = [[n, num(m, 1), num(m / base, 2)] for n, m in med.items()]
    lines = markdown_table(("variant", "ms per step (median)", "vs plain+svi"), rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out / "gp_step_time.json",
        json.dumps(
            {
                "threads": a.threads,
                "block": a.block,
                "reference": a.reference,
                "compile_s": compile_s,
                "ms": ms,
                "median": med,
            }
        ).encode(),
    )
    print("\n".join(lines))
    for ours, ref in RATIOS:
        if ref in ms and ours in ms:  # each block of ours against the same round's other block
            r = block_ratios(ms[ours], ms[ref])
            print(f"{ours} / {ref}, block by block: median {r['median']:.2f} "
                  f"({r['min']:.2f}-{r['max']:.2f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
