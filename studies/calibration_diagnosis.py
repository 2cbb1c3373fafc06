"""Where a trained model's overconfidence comes from (issue 33, item 3: diagnose first).

For one run and its data, on the training, validation and test splits, by manoeuvre phase
(all forecasts, the crossing ones, lane keeping), at 3 s ahead on the lateral axis:

* ``cov90``: how often the central 90 % interval holds the outcome;
* ``spread_ratio``: RMSE over the root mean predictive variance (1: the spread is as wide as
  the errors; above 1: overconfident);
* ``latent_share``: the share of the predictive variance that comes from the spread of the
  components' means over the samples of z (the latent path), the rest being the decoder's own
  scale;
* ``at_floor``: the share of component scales within 5 % of the decoder's floor
  (``min_scale`` in normalised units);
* ``kl``: for a latent model, KL(q(z | context, targets) || q(z | context)) per task, in nats:
  how much the targets move the latent path (near 0: the latent path is not used).

If the training split is covered as badly as the test split, the model is overconfident on the
data it fitted, not only out of distribution.

    python studies/calibration_diagnosis.py --run RUN --data DATA \\
        --out diag.json [--max-scenarios 200] [--samples 32]

Writes ``--out`` (JSON) and prints a markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from arnp_pyro.experiments.common import load_data, write_json
from arnp_pyro.inference.checkpoint import load_run
from arnp_pyro.inference.evaluate import collect
from arnp_pyro.inference.metrics import horizon_index, pit_values
from arnp_pyro.tables import markdown_table, num

__all__ = ["diagnose_split", "main"]

GROUPS = ("all", "crossing", "keep")


def _kl(model, tasks, pairs) -> np.ndarray:
    """KL(q(z | s_T) || q(z | s_C)) per task (nats), for a model with a latent path."""
    enc = getattr(model, "latent_encoder", None)
    if enc is None:
        return np.zeros(0)
    out = []
    with torch.no_grad():
        for i in range(0, len(pairs), 256):
            b = model.normalizer.transform(tasks.batch(pairs[i : i + 256]))
            hc, ht = model.encode(b)[:2]
            lp, sp = enc(hc, b.yc, b.mask_c)  # [B, 1, dz] the conditional prior
            lq, sq = model.posterior(b, hc, ht)  # [B, 1, dz] q(z | s_T)
            kl = torch.distributions.kl_divergence(
                torch.distributions.Normal(lq, sq), torch.distributions.Normal(lp, sp)
            )
            out.append(kl.sum(-1).flatten().numpy())
    return np.concatenate(out)


def _group(f, idx, j, floor_m) -> dict:
    """The numbers of one group of forecasts ``idx`` at target frame ``j`` (lateral)."""
    g = f.select(idx)
    m = g.mask[:, j]
    loc, scale, y = g.loc[:, m, j, 0], g.scale[:, m, j, 0], g.y[m, j, 0]  # [S, n], [n]
    if y.numel() == 0:
        return {"n": 0}
    mean = loc.mean(0)
    var_between = loc.var(0, unbiased=False)  # the latent path's share
    var_within = (scale**2).mean(0)
    var = var_between + var_within
    pit = pit_values(g.loc[:, m, j, :1], g.scale[:, m, j, :1], g.y[m, j, :1])[..., 0]
    rmse = float(((mean - y) ** 2).mean().sqrt())
    return {
        "n": int(y.numel()),
        "cov90": float(((pit - 0.5).abs() <= 0.45).float().mean()),
        "rmse": rmse,
        "pred_sd": float(var.mean().sqrt()),
        "spread_ratio": rmse / max(float(var.mean().sqrt()), 1e-12),
        "latent_share": float(var_between.sum() / var.sum().clamp_min(1e-12)),
        "at_floor": float((scale <= floor_m[0] * 1.05).float().mean()),
    }


def diagnose_split(model, tasks, num_samples: int, seed: int, horizon_s: float = 3.0) -> dict:
    """The numbers of the module docstring for one split's evaluation tasks."""
    f = collect(model, tasks, num_samples, seed)
    j = horizon_index(f.lead, horizon_s)
    cfg = getattr(model, "config", None)
    min_scale = float(getattr(cfg, "min_scale", 0.0) or 0.0)
    y_scale = model.normalizer.y_scale if model.normalizer is not None else [1.0, 1.0]
    floor_m = [min_scale * float(s) for s in y_scale]  # the decoder's floor, metres
    phases = f.phase or ["all"] * f.y.shape[0]
    out = {}
    for g in GROUPS:
        idx = [i for i, p in enumerate(phases) if g == "all" or p == g]
        out[g] = _group(f, idx, j, floor_m) if idx else {"n": 0}
        if idx and getattr(model, "latent_encoder", None) is not None:
            pairs = [tasks.eval_pairs[i] for i in idx]
            out[g]["kl"] = float(np.mean(_kl(model, tasks, pairs)))
    return out


def _subset(sset, split: str, max_scenarios: int | None, seed: int):
    part = sset.split(split)
    ids = list(part.scenarios["scenario_id"])
    if max_scenarios and len(ids) > max_scenarios:
        ids = list(np.random.default_rng(seed).permutation(ids)[:max_scenarios])
        part = part.subset(ids)
    return part


def _table(res: dict) -> list[str]:
    rows = []
    for split, groups in res["splits"].items():
        for g, r in groups.items():
            if not r.get("n"):
                continue
            rows.append([split, g, r["n"], num(r["cov90"], 2), num(r["rmse"], 2),
                         num(r["pred_sd"], 2), num(r["spread_ratio"], 2),
                         num(r["latent_share"], 2), num(r["at_floor"], 3),
                         num(r.get("kl"), 2)])  # fmt: skip
    header = ("split", "forecasts", "n", "cov90 3 s", "RMSE 3 s (m)", "predictive sd (m)",
              "RMSE / sd", "latent share", "at floor", "KL (nats)")  # fmt: skip
    return markdown_table(header, rows)


def main(argv=None) -> int:
    from arnp_pyro.data import TaskSet

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a run folder (best.pt is used)")
    p.add_argument("--data", required=True, help="the data set the run was trained on")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--splits", default="train,val,test")
    p.add_argument("--max-scenarios", type=int, default=200, help="per split, drawn with --seed")
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    model, task_config, run_cfg = load_run(a.run)
    sset = load_data(a.data, 0, a.seed)
    res = {"run": a.run, "data": a.data, "model": run_cfg["model"], "splits": {}}
    for split in a.splits.split(","):
        tasks = TaskSet(_subset(sset, split, a.max_scenarios, a.seed), task_config)
        res["splits"][split] = diagnose_split(model, tasks, a.samples, a.seed)
    write_json(a.out, res)
    print("\n".join(_table(res)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
