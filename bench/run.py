"""``make bench``: the project's performance targets, measured on this machine, as JSON + markdown.

Sections (each a function returning its part of ``bench.json``; ``--only`` picks some):

* ``overhead``: ms per ARNP training step, batch 16, one thread: the library's Pyro step against
  a plain-PyTorch step of the same modules with eq. 5 by hand (``bench/steps.py``), interleaved,
  and against itself with the window encoder through ``nn.GRU`` over every window;
* ``throughput``: training tasks per second of every trainable model (``fit``, batch 16);
* ``latency``: one scenario, 100 samples of a 4 s horizon at 10 Hz, one thread, p50 / p99 over
  repeated calls; batched forecasts per second on ``--threads`` threads;
* ``simulator``: scenarios per second on one core;
* ``memory``: peak resident memory of a training run and of prediction, each its own process;
* ``scaling``: ms per step and the activation memory saved for backward against context and
  target points, window length L, batch size, and prediction ms against samples S (a figure);
* ``extract``: ``arnp ngsim extract`` on a generated NGSIM-format file of ``--extract-rows``
  rows (default 10 million) and on one of a tenth of that: wall time and peak memory, each in
  its own process (bounded memory: the same peak for both);
* ``highd``: ``arnp import`` of a generated highD recording of ``--highd-mb`` MB of tracks
  (default 1024) and of one of a tenth of that: wall time and peak memory, each in its own
  process (bounded memory: under 2 GB, and close to the tenth's);
* ``data``: the data path against the number of simulated scenarios (``--data-sizes``, up to
  10 000): simulating into a folder part by part, building the task set from it part by part,
  fitting the normaliser and making 20 training batches of 16, each size in its own process
  (wall time and peak memory: bounded by a part, whatever the size);
* ``pretrain``: ARNP pretrained on ``--pretrain-scenarios`` simulated scenarios (default
  10 000) to its early stop, in a fresh process on ``--threads`` cores: ``simulate_to`` a folder
  in two processes, then ``arnp train --data FOLDER --steps --pretrain-max-steps --patience 3``
  (a validation every 250 steps); wall time of each part and the peak memory;
* ``reproduce``: the wall time of ``arnp reproduce --quick`` read from a finished run's
  ``metrics.json`` (``--reproduce-metrics``, default ``demo_out/metrics.json``; ``make demo``).

Every figure is the median of several repetitions; the machine and versions head the report.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from steps import block_ratios, prepared_batches, time_steps  # noqa: E402

from arnp_pyro.data import SimConfig, TaskConfig, TaskSet, simulate  # noqa: E402
from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.tables import markdown_table  # noqa: E402

SECTIONS = ("overhead", "throughput", "latency", "simulator", "memory", "scaling", "extract",
            "highd", "data", "pretrain", "reproduce")  # fmt: skip
TARGETS = {
    "step_ms": 60.0,
    "overhead_ratio": 1.05,
    "latency_p50_ms": 10.0,
    "simulator_per_s": 50.0,
    "reproduce_quick_s": 90.0,  # issue 55: make demo's job in ninety seconds
    "extract_peak_mb": 2048.0,
    "highd_peak_mb": 2048.0,
    "pretrain_s": 1200.0,
}


def machine(threads: int) -> dict:
    import pyro

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "pyro": pyro.__version__,
        "numpy": np.__version__,
        "threads": threads,
        "cpus": len(__import__("os").sched_getaffinity(0)),
        "processor": _cpu_model() or platform.processor() or platform.machine(),
        "simd": _simd(),
    }


def _cpu_model() -> str:
    """The first processor's model name, family and model (Linux's ``/proc/cpuinfo``; empty
    elsewhere): a virtual machine may name only the vendor's line, and the same code measured
    almost three times as fast on one 2-core "AMD EPYC" as on another (docs/log/performance.md)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    first = {}
    for ln in text.splitlines():
        key, _, value = ln.partition(":")
        first.setdefault(key.strip(), value.strip())
    if "model name" not in first:
        return ""
    family, model = first.get("cpu family", "?"), first.get("model", "?")
    return f"{first['model name']} (family {family}, model {model})"


def _simd() -> str:
    """The widest of numpy's SIMD targets found on this processor (AVX512F or AVX2, say)."""
    from numpy._core._multiarray_umath import __cpu_features__ as found

    return next((f for f in ("AVX512F", "AVX2", "SSE42") if found.get(f)), "baseline")


def _tasks(n: int, seed: int, protocol: str = "paper"):
    sset = simulate(n_scenarios=n, seed=seed).with_split(seed=seed)
    tc = TaskConfig(protocol=protocol)
    return {s: TaskSet(sset.split(s), tc) for s in ("train", "val", "test")}


def overhead(a, tasks) -> dict:
    torch.set_num_threads(1)
    norm, batches, data_ms = prepared_batches(tasks["train"], 8, 16, a.seed)
    med, blocks = time_steps(norm, batches, block=a.block, repeats=a.repeats, seed=a.seed)
    torch.set_num_threads(a.threads)
    return {
        "batch_size": 16,
        "threads": 1,
        "ms_per_step": med,
        "blocks_ms": blocks,
        "data_ms_per_batch": data_ms,
        "ratio_svi_to_torch": med["pyro_svi"] / med["torch"],
        "ratio_loss_to_torch": med["pyro_loss"] / med["torch"],
        # the window encoder's frames shared against nn.GRU over every window, block by block
        "ratio_shared_frames_blocks": block_ratios(
            blocks["pyro_loss"], blocks["pyro_loss_module_rnn"]
        )["ratios"],
    }


def throughput(a, tasks) -> dict:
    from arnp_pyro.inference import FitConfig, fit
    from arnp_pyro.models import REGISTRY, build

    torch.set_num_threads(1)
    out = {}
    for name in sorted(REGISTRY):
        m = build(name, seed=a.seed)
        if not m.trainable:
            continue
        big = 10**9
        cfg = FitConfig(steps=a.fit_steps, batch_size=16, val_every=big, log_every=big,
                        checkpoint_every=big, seed=a.seed)  # fmt: skip
        r = fit(m, tasks["train"], None, cfg, progress=False)
        out[name] = {
            "tasks_per_s": round(16 * r.steps_per_second, 1),
            "ms_per_step": round(1000 / r.steps_per_second, 1),
            "parameters": sum(p.numel() for p in m.parameters()),
        }
    torch.set_num_threads(a.threads)
    return out


def _trained_arnp(tasks, seed: int, steps: int = 30):
    from arnp_pyro.inference import FitConfig, fit
    from arnp_pyro.models import build

    m = build("arnp", seed=seed)
    big = 10**9
    fit(m, tasks["train"], None, FitConfig(steps=steps, val_every=big, log_every=big,
        checkpoint_every=big, seed=seed), progress=False)  # fmt: skip
    return m.eval()


def latency(a, tasks) -> dict:
    from arnp_pyro.inference import predict

    m = _trained_arnp(tasks, a.seed)
    te = tasks["test"]
    one = te.batch(te.eval_pairs[:1])
    horizon = int(one.lead.shape[1])
    torch.set_num_threads(1)
    for _ in range(5):
        predict(m, one, 100, seed=0)
    ms = []
    for i in range(a.latency_calls):
        t = time.perf_counter()
        predict(m, one, 100, seed=i)
        ms.append(1000 * (time.perf_counter() - t))
    torch.set_num_threads(a.threads)
    big = te.batch(te.eval_pairs[:256])
    predict(m, big, 100, seed=0)
    reps = []
    for i in range(3):
        t = time.perf_counter()
        predict(m, big, 100, seed=i)
        reps.append(time.perf_counter() - t)
    return {
        "samples": 100,
        "targets": horizon,
        "threads_single": 1,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "calls": len(ms),
        "batched": {
            "threads": a.threads,
            "forecasts": len(big.scenario),
            "forecasts_per_s": len(big.scenario) / statistics.median(reps),
        },
    }


def simulator(a) -> dict:
    from arnp_pyro.data.simulator import simulate_worlds

    torch.set_num_threads(1)
    rates = []
    for r in range(3):
        cfg = SimConfig(n_scenarios=a.n_scenarios, seed=100 + r)
        t = time.perf_counter()
        simulate(cfg)
        rates.append(a.n_scenarios / (time.perf_counter() - t))
    t = time.perf_counter()
    _, rejected = simulate_worlds(SimConfig(n_scenarios=a.n_scenarios, seed=100))
    worlds_s = time.perf_counter() - t
    torch.set_num_threads(a.threads)
    return {
        "scenarios": a.n_scenarios,
        "scenarios_per_s": statistics.median(rates),
        "repetitions": rates,
        "worlds_only_per_s": a.n_scenarios / worlds_s,
        "rejected_attempts": rejected,
    }


def _child(code: str, timeout: int = 900) -> dict:
    """Run ``code`` in a fresh interpreter; its last stdout line is JSON; adds the child's wall
    time and peak resident memory (MB, the child's own high-water mark, Linux)."""
    # VmHWM, not ru_maxrss: on Linux ru_maxrss survives exec, so a child would report the
    # parent's size at fork when that is larger than its own peak
    tail = (
        "\nimport json as _j\n"
        "_hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
        "print(_j.dumps({**RESULT, 'peak_rss_mb': int(_hwm.split()[1]) / 1024}))"
    )
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code + tail], capture_output=True, text=True,
                       timeout=timeout)  # fmt: skip
    if p.returncode:
        raise RuntimeError(f"benchmark child failed ({p.returncode}):\n{p.stderr[-2000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["wall_s"] = time.perf_counter() - t
    return res


_MEM_SETUP = """
import torch
torch.set_num_threads({threads})
from arnp_pyro.data import TaskConfig, TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit, predict
from arnp_pyro.models import build
s = simulate(n_scenarios={n}, seed={seed}).with_split(seed={seed})
tr = TaskSet(s.split("train"), TaskConfig(protocol="paper"))
te = TaskSet(s.split("test"), TaskConfig(protocol="paper"))
m = build("arnp", seed={seed})
big = 10**9
"""


def memory(a) -> dict:
    setup = _MEM_SETUP.format(threads=a.threads, n=a.tasks_scenarios, seed=a.seed)
    base = _child(setup + "RESULT = {}\n")
    train = _child(setup + (
        f"r = fit(m, tr, None, FitConfig(steps={a.fit_steps}, batch_size=16, val_every=big, "
        "log_every=big, checkpoint_every=big), progress=False)\nRESULT = {}\n"
    ))  # fmt: skip
    pred = _child(setup + (
        "fit(m, tr, None, FitConfig(steps=2, val_every=big, log_every=big, "
        "checkpoint_every=big), progress=False)\n"
        "b = te.batch(te.eval_pairs[:256])\np = predict(m, b, 100, seed=0)\n"
        "RESULT = {'forecasts': len(b.scenario)}\n"
    ))  # fmt: skip
    return {
        "data_and_model_mb": base["peak_rss_mb"],
        "training_mb": train["peak_rss_mb"],
        "prediction_256x100_mb": pred["peak_rss_mb"],
        "note": "peak RSS of a fresh process: simulated data + model, then + training "
        f"({a.fit_steps} steps, batch 16), or + predicting 256 forecasts x 100 samples",
    }


_DATA_CODE = """
import shutil, tempfile, time, torch
torch.set_num_threads(1)
from arnp_pyro.data import Normalizer, TaskConfig, TaskSet, simulate_to
def hwm():
    return int([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]) / 1024
tmp = tempfile.mkdtemp(prefix="arnp-bench-data-")
try:
    t = time.perf_counter()
    folder = simulate_to(tmp + "/set", n_scenarios={n}, seed={seed})
    t_sim = time.perf_counter() - t
    sim_mb = hwm()
    rows = folder.n_rows
    t = time.perf_counter()
    ts = TaskSet(folder, TaskConfig(protocol="causal"))
    t_tasks = time.perf_counter() - t
    tensor_mb = ts.tensors.nbytes / 1e6
    t = time.perf_counter()
    norm = Normalizer.fit(ts, seed={seed})
    t_norm = time.perf_counter() - t
    g = torch.Generator().manual_seed({seed})
    t = time.perf_counter()
    for _ in range(20):
        idx = torch.randint(len(ts.train_pairs), (16,), generator=g).tolist()
        b = ts.batch([ts.train_pairs[i] for i in idx])
    t_batch = (time.perf_counter() - t) / 20
finally:
    shutil.rmtree(tmp, ignore_errors=True)
RESULT = dict(scenarios={n}, track_rows=rows, train_pairs=len(ts.train_pairs),
              simulate_s=t_sim, tasks_s=t_tasks, normaliser_s=t_norm, batch_ms=1e3 * t_batch,
              simulate_peak_mb=sim_mb, tensors_mb=tensor_mb)
"""


def data_scale(a) -> dict:
    """The data path at each of ``--data-sizes``, each in a fresh process (1 thread)."""
    sizes = [int(x) for x in a.data_sizes.split(",") if x]
    rows = [_child(_DATA_CODE.format(n=n, seed=a.seed), timeout=3600) for n in sizes]
    return {"sizes": rows, "note": "simulate_to a folder, part by part (1 core) -> "
            "TaskSet(folder, causal), read part by part -> Normalizer.fit -> 20 training "
            "batches of 16; peak MB: the process's high-water mark, after simulating and at the "
            "end; tensors MB: what the task set holds"}  # fmt: skip


def _synthetic_batch(B, Nc, Nt, L, F, gen):
    from arnp_pyro.data.tasks import Batch

    return Batch(
        xc=torch.randn(B, Nc, L, F, generator=gen),
        yc=torch.randn(B, Nc, 2, generator=gen),
        xt=torch.randn(B, Nt, L, F, generator=gen),
        yt=torch.randn(B, Nt, 2, generator=gen),
        mask_c=torch.ones(B, Nc, dtype=torch.bool),
        mask_t=torch.ones(B, Nt, dtype=torch.bool),
        t0=torch.zeros(B),
        lead=(torch.arange(1, Nt + 1) * 0.1).expand(B, Nt).contiguous(),
        scenario=[f"s{i}" for i in range(B)],
    )


def _step_cost(model, batch, reps: int) -> tuple[float, float]:
    """(median ms of forward + backward of eq. 5, MB of tensors saved for backward)."""
    from steps import torch_eq5_loss

    saved = [0]

    def pack(t):
        saved[0] += t.numel() * t.element_size()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        torch_eq5_loss(model, batch).backward()
    ms = []
    for _ in range(reps):
        t = time.perf_counter()
        torch_eq5_loss(model, batch).backward()
        ms.append(1000 * (time.perf_counter() - t))
    model.zero_grad(set_to_none=True)
    return statistics.median(ms), saved[0] / 2**20


def scaling(a, out: Path) -> dict:
    from arnp_pyro.data.tasks import N_FEATURES
    from arnp_pyro.inference import predict
    from arnp_pyro.models import build

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(a.seed)
    model = build("arnp", seed=a.seed)
    base = {"B": 16, "Nc": 31, "Nt": 40, "L": 10}
    grid = {
        "Nc": [8, 16, 31, 64, 128, 256],
        "Nt": [10, 20, 40, 80, 160, 320],
        "L": [1, 5, 10, 20, 40],
        "B": [4, 8, 16, 32, 64],
    }
    res = {"base": base, "step": {}}
    for knob, values in grid.items():
        rows = []
        for v in values:
            shape = {**base, knob: v}
            b = _synthetic_batch(shape["B"], shape["Nc"], shape["Nt"], shape["L"], N_FEATURES, gen)
            ms, mb = _step_cost(model, b, a.scaling_reps)
            rows.append({"value": v, "ms": ms, "saved_mb": mb})
        res["step"][knob] = rows
    # prediction against the number of samples S (one batch of 16 forecasts)
    from arnp_pyro.data import Normalizer

    model.normalizer = Normalizer()  # identity: the synthetic inputs are standardised already
    rows = []
    b = _synthetic_batch(16, 31, 40, 10, N_FEATURES, gen)
    model.eval()
    for S in (1, 10, 32, 100, 300, 1000):
        predict(model, b, S, seed=0)
        ms = []
        for i in range(a.scaling_reps):
            t = time.perf_counter()
            predict(model, b, S, seed=i)
            ms.append(1000 * (time.perf_counter() - t))
        rows.append({"value": S, "ms": statistics.median(ms)})
    res["predict_samples"] = rows
    torch.set_num_threads(a.threads)
    _scaling_figure(res, out / "scaling.png")
    return res


def _scaling_figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(res["step"].items())  # (knob, rows) per size varied
    fig, axes = plt.subplots(2, len(panels) + 1, figsize=(3.1 * (len(panels) + 1), 5.6))
    labels = {"Nc": "context points Nc", "Nt": "target points Nt", "L": "window length L",
              "B": "batch size B"}  # fmt: skip
    for j, (knob, rows) in enumerate(panels):
        xs = [r["value"] for r in rows]
        for i, (key, yl) in enumerate((("ms", "ms per step"), ("saved_mb", "MB saved for bwd"))):
            ax = axes[i][j]
            ys = [r[key] for r in rows]
            ax.plot(xs, ys, marker="o")
            # the line through the base point: linear growth would follow it
            b0 = next(r for r in rows if r["value"] == res["base"][knob])
            ax.plot(xs, [b0[key] * x / res["base"][knob] for x in xs], "k:", lw=1,
                    label="linear from base")  # fmt: skip
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(labels[knob], fontsize=8)
            ax.set_ylabel(yl, fontsize=8)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    ax = axes[0][-1]
    rows = res.get("predict_samples") or []
    if rows:
        ax.plot([r["value"] for r in rows], [r["ms"] for r in rows], marker="o")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("samples S (predict, 16 forecasts)", fontsize=8)
        ax.set_ylabel("ms per call", fontsize=8)
        ax.grid(alpha=0.3)
    axes[1][-1].axis("off")
    fig.suptitle(f"ARNP training step (eq. 5, forward + backward), one thread; base {res['base']}",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _extract_one(rows: int, seed: int, out: Path) -> dict:
    from ngsim_file import write_large_ngsim

    path = out / f"ngsim_{rows}.txt"
    t = time.perf_counter()
    info = write_large_ngsim(path, rows, seed=seed)
    gen_s = time.perf_counter() - t
    size_mb = path.stat().st_size / 2**20
    dest = out / f"ngsim_{rows}_out"
    try:
        res = _child(
            "from arnp_pyro.cli import main\n"
            f"rc = main(['ngsim', 'extract', '--input', {str(path)!r}, '--out', "
            f"{str(dest)!r}, '--quiet'])\n"
            "import pandas as pd\n"
            f"sc = pd.read_parquet({str(dest / 'scenarios.parquet')!r})\n"
            f"n = pd.read_parquet({str(dest / 'tracks.parquet')!r}, columns=['frame']).shape[0]\n"
            "RESULT = {'rc': rc, 'scenarios': len(sc), 'track_rows': n}\n",
            timeout=1800,
        )
    finally:
        path.unlink(missing_ok=True)
        shutil.rmtree(dest, ignore_errors=True)
    return {"rows": info["rows"], "file_mb": size_mb, "generate_s": gen_s, **res}


def extract(a, out: Path) -> dict:
    """The extraction at ``--extract-rows`` and at a tenth of it: bounded memory means the
    same peak for both."""
    small = _extract_one(a.extract_rows // 10, a.seed, out)
    return {**_extract_one(a.extract_rows, a.seed, out), "tenth": small}


def _highd_one(mb: float, out: Path) -> dict:
    from highd_file import write_large_highd

    src, dest = out / f"highd_{mb:g}mb", out / f"highd_{mb:g}mb_out"
    t = time.perf_counter()
    info = write_large_highd(src, mb)
    gen_s = time.perf_counter() - t
    try:
        res = _child(
            "from arnp_pyro.cli import main\n"
            f"rc = main(['import', '--input', {str(src)!r}, '--out', {str(dest)!r}])\n"
            "import pandas as pd\n"
            f"sc = pd.read_parquet({str(dest / 'scenarios.parquet')!r})\n"
            f"n = pd.read_parquet({str(dest / 'tracks.parquet')!r}, columns=['frame']).shape[0]\n"
            "RESULT = {'rc': rc, 'scenarios': len(sc), 'track_rows': n}\n",
            timeout=3600,
        )
    finally:
        shutil.rmtree(src, ignore_errors=True)
        shutil.rmtree(dest, ignore_errors=True)
    return {**info, "generate_s": gen_s, **res}


def highd(a, out: Path) -> dict:
    """``arnp import`` of a highD recording of ``--highd-mb`` MB and of a tenth of it."""
    small = _highd_one(a.highd_mb / 10, out)
    return {**_highd_one(a.highd_mb, out), "tenth": small}


_PRETRAIN_CODE = """
import json, shutil, tempfile, time
from arnp_pyro.cli import main
from arnp_pyro.data import simulate_to
tmp = tempfile.mkdtemp(prefix="arnp-bench-pretrain-")
try:
    t = time.perf_counter()
    simulate_to(tmp + "/sim", n_scenarios={n}, seed={seed}, workers={threads})
    t_sim = time.perf_counter() - t
    t = time.perf_counter()
    rc = main(["train", "--model", "arnp", "--data", tmp + "/sim", "--steps", "{steps}",
               "--patience", "3", "--seed", "{seed}", "--threads", "{threads}", "--out",
               tmp + "/run", "--quiet"])
    t_train = time.perf_counter() - t
    log = [json.loads(x) for x in open(tmp + "/run/log.jsonl")]
finally:
    shutil.rmtree(tmp, ignore_errors=True)
val = [r for r in log if r.get("val_nll") is not None]
RESULT = dict(rc=rc, scenarios={n}, simulate_s=t_sim, train_s=t_train,
              last_step=max(r.get("step", 0) for r in log), validations=len(val),
              best_val_nll=min(r["val_nll"] for r in val) if val else None)
"""


def pretrain(a) -> dict:
    """ARNP pretrained on ``--pretrain-scenarios`` simulated scenarios to its early stop."""
    code = _PRETRAIN_CODE.format(n=a.pretrain_scenarios, seed=a.seed, threads=a.threads,
                                 steps=a.pretrain_max_steps)  # fmt: skip
    res = _child(code, timeout=4 * 3600)
    res["total_s"] = res["simulate_s"] + res["train_s"]
    res["stopped_early"] = res["last_step"] < a.pretrain_max_steps
    return res


def reproduce_time(a) -> dict:
    p = Path(a.reproduce_metrics)
    if not p.exists():
        return {"measured": False, "note": f"{p} not found: run `make demo` first"}
    m = json.loads(p.read_text())
    return {"measured": True, "seconds": m.get("seconds"), "from": str(p),
            "quick": m.get("config", {}).get("quick")}  # fmt: skip


def _met(value, target, below=True) -> str:
    if value is None:
        return "not measured"
    ok = value <= target if below else value >= target
    return "met" if ok else "not met"


def target_rows(res: dict) -> list[list[str]]:
    """(target, measured, goal, met) of each measured performance target."""
    T, rows = TARGETS, []
    o = res.get("overhead")
    if o:
        ms = o["ms_per_step"]
        rows += [
            ["ARNP step, `SVI.step` (batch 16, 1 thread)", f"{ms['pyro_svi']:.1f} ms",
             f"<= {T['step_ms']:g} ms", _met(ms["pyro_svi"], T["step_ms"])],
            [f"Pyro overhead: `SVI.step` / plain torch ({ms['torch']:.1f} ms)",
             f"{o['ratio_svi_to_torch']:.3f}", f"<= {T['overhead_ratio']}",
             _met(o["ratio_svi_to_torch"], T["overhead_ratio"])],
            [f"Pyro overhead: fit's step (loss in a torch loop, {ms['pyro_loss']:.1f} ms)",
             f"{o['ratio_loss_to_torch']:.3f}", f"<= {T['overhead_ratio']}",
             _met(o["ratio_loss_to_torch"], T["overhead_ratio"])],
        ]  # fmt: skip
    la = res.get("latency")
    if la:
        rows.append([
            f"prediction latency p50 (1 scenario, 100 samples x {la['targets']} targets, 1 thread)",
            f"{la['p50_ms']:.1f} ms (p99 {la['p99_ms']:.1f})", f"<= {T['latency_p50_ms']:g} ms",
            _met(la["p50_ms"], T["latency_p50_ms"]),
        ])  # fmt: skip
    s = res.get("simulator")
    if s:
        rows.append(["simulator, 1 core", f"{s['scenarios_per_s']:.1f} scenarios/s",
                     f">= {T['simulator_per_s']:g}",
                     _met(s["scenarios_per_s"], T["simulator_per_s"], below=False)])  # fmt: skip
    r = res.get("reproduce")
    if r:
        sec = r.get("seconds")
        shown = f"{sec if sec is not None else '-'} s"
        goal = f"<= {T['reproduce_quick_s']:g} s"
        rows.append(["`arnp reproduce --quick` wall time", shown, goal,
                     _met(sec, T["reproduce_quick_s"])])  # fmt: skip
    e = res.get("extract")
    if e:
        rows.append([f"`arnp ngsim extract`, {e['rows'] / 1e6:.1f} M rows ({e['file_mb']:.0f} MB)",
                     f"{e['wall_s']:.0f} s, peak {e['peak_rss_mb']:.0f} MB",
                     f"peak < {T['extract_peak_mb']:g} MB",
                     _met(e["peak_rss_mb"], T["extract_peak_mb"])])  # fmt: skip
        if e.get("tenth"):
            t10 = e["tenth"]
            rows.append([f"the same, {t10['rows'] / 1e6:.1f} M rows",
                         f"{t10['wall_s']:.0f} s, peak {t10['peak_rss_mb']:.0f} MB",
                         "the same peak (bounded)",
                         _met(e["peak_rss_mb"], 1.25 * t10["peak_rss_mb"])])  # fmt: skip
    h = res.get("highd")
    if h:
        rows.append([f"`arnp import` of a highD recording, {h['rows'] / 1e6:.1f} M rows "
                     f"({h['file_mb']:.0f} MB)",
                     f"{h['wall_s']:.0f} s, peak {h['peak_rss_mb']:.0f} MB",
                     f"peak < {T['highd_peak_mb']:g} MB",
                     _met(h["peak_rss_mb"], T["highd_peak_mb"])])  # fmt: skip
        t10 = h["tenth"]
        rows.append([f"the same, {t10['rows'] / 1e6:.1f} M rows ({t10['file_mb']:.0f} MB)",
                     f"{t10['wall_s']:.0f} s, peak {t10['peak_rss_mb']:.0f} MB",
                     "-", "for comparison"])  # fmt: skip
    p = res.get("pretrain")
    if p:
        stop = "its early stop" if p["stopped_early"] else "the step limit (no early stop)"
        rows.append([f"ARNP pretrained on {p['scenarios']} simulated scenarios to {stop} "
                     f"(step {p['last_step']}; simulate {p['simulate_s']:.0f} s, train "
                     f"{p['train_s']:.0f} s)",
                     f"{p['total_s']:.0f} s, peak {p['peak_rss_mb']:.0f} MB",
                     f"<= {T['pretrain_s']:g} s", _met(p["total_s"], T["pretrain_s"])])  # fmt: skip
    return rows


def report(res: dict) -> list[str]:
    lines = ["# arnp-pyro benchmarks", "", f"Command: `{res['command']}`", "",
             f"Machine: {res['machine']}", ""]  # fmt: skip
    lines += markdown_table(("target", "measured", "goal", ""), target_rows(res))
    o, la = res.get("overhead"), res.get("latency")
    lines.append("")
    if o:
        blocks = {k: [round(x, 1) for x in v] for k, v in o["blocks_ms"].items()}
        lines += [f"Per-block step times (ms): {json.dumps(blocks)}; building one batch of 16 "
                  f"tasks: {o['data_ms_per_batch']:.1f} ms.", ""]  # fmt: skip
        if o.get("ratio_shared_frames_blocks"):
            b = o["blocks_ms"]
            r = block_ratios(b["pyro_loss"], b["pyro_loss_module_rnn"])
            lines += [f"fit's step with the window encoder's frames shared / through `nn.GRU` "
                      f"over every window, block by block: median {r['median']:.3f} "
                      f"({r['min']:.3f}-{r['max']:.3f}).", ""]  # fmt: skip
    if res.get("throughput"):
        rows = [[n, v["parameters"], v["tasks_per_s"], v["ms_per_step"]]
                for n, v in res["throughput"].items()]  # fmt: skip
        header = ("model", "parameters", "training tasks/s (batch 16, 1 thread)", "ms per step")
        lines += [*markdown_table(header, rows), ""]
    if la:
        b = la["batched"]
        lines += [f"Batched prediction: {b['forecasts_per_s']:.0f} forecasts/s (100 samples, "
                  f"{b['forecasts']} at once, {b['threads']} threads).", ""]  # fmt: skip
    m = res.get("memory")
    if m:
        lines += [f"Peak memory: data + model {m['data_and_model_mb']:.0f} MB, training "
                  f"{m['training_mb']:.0f} MB, prediction {m['prediction_256x100_mb']:.0f} MB "
                  f"({m['note']}).", ""]  # fmt: skip
    sc = res.get("scaling")
    if sc:
        lines += ["Scaling (`scaling.png`), ms per training step / MB saved for backward:", ""]
        for knob, rows in sc["step"].items():
            cells = ", ".join(
                f"{r['value']}: {r['ms']:.0f} ms / {r['saved_mb']:.0f} MB" for r in rows
            )
            lines.append(f"- {knob}: {cells}")
        if sc.get("predict_samples"):
            cells = ", ".join(f"{r['value']}: {r['ms']:.1f} ms" for r in sc["predict_samples"])
            lines.append(f"- predict, samples S: {cells}")
        lines.append("")
    d = res.get("data")
    if d:
        header = ("scenarios", "track rows", "training pairs", "simulate s", "task set s",
                  "normaliser s", "batch of 16 (ms)", "peak MB simulating", "peak MB",
                  "tensors MB")  # fmt: skip
        rows = [[r["scenarios"], r["track_rows"], r["train_pairs"], f"{r['simulate_s']:.1f}",
                 f"{r['tasks_s']:.1f}", f"{r['normaliser_s']:.1f}", f"{r['batch_ms']:.1f}",
                 f"{r.get('simulate_peak_mb', float('nan')):.0f}", f"{r['peak_rss_mb']:.0f}",
                 f"{r.get('tensors_mb', float('nan')):.0f}"]
                for r in d["sizes"]]  # fmt: skip
        lines += [f"The data path against its size ({d['note']}):", "",
                  *markdown_table(header, rows), ""]  # fmt: skip
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated of {SECTIONS}")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--fit-steps", type=int, default=40)
    ap.add_argument("--tasks-scenarios", type=int, default=40)
    ap.add_argument("--latency-calls", type=int, default=200)
    ap.add_argument("--n-scenarios", "--sim-scenarios", dest="n_scenarios", type=int, default=256)
    ap.add_argument("--data-sizes", default="300,1000,10000")
    ap.add_argument("--scaling-reps", type=int, default=3)
    ap.add_argument("--extract-rows", type=int, default=10_000_000)
    ap.add_argument("--highd-mb", type=float, default=1024.0)
    ap.add_argument("--pretrain-scenarios", type=int, default=10_000)
    ap.add_argument("--pretrain-max-steps", type=int, default=20_000)
    ap.add_argument("--reproduce-metrics", default="demo_out/metrics.json")
    a = ap.parse_args(argv)
    only = [s for s in a.only.split(",") if s]
    bad = sorted(set(only) - set(SECTIONS))
    if bad:
        ap.error(f"--only: unknown section(s) {bad}; choose from {SECTIONS}")
    torch.set_num_threads(a.threads)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {
        "machine": machine(a.threads),
        "command": "python bench/run.py " + " ".join(argv or sys.argv[1:]),
    }
    tasks = (
        _tasks(a.tasks_scenarios, a.seed)
        if {"overhead", "throughput", "latency"} & set(only)
        else None
    )
    steps = {
        "overhead": lambda: overhead(a, tasks),
        "throughput": lambda: throughput(a, tasks),
        "latency": lambda: latency(a, tasks),
        "simulator": lambda: simulator(a),
        "memory": lambda: memory(a),
        "scaling": lambda: scaling(a, out),
        "extract": lambda: extract(a, out),
        "highd": lambda: highd(a, out),
        "pretrain": lambda: pretrain(a),
        "data": lambda: data_scale(a),
        "reproduce": lambda: reproduce_time(a),
    }
    for name in only:
        t = time.perf_counter()
        res[name] = steps[name]()
        res.setdefault("seconds", {})[name] = round(time.perf_counter() - t, 1)
        print(f"[bench] {name}: {res['seconds'][name]} s", flush=True)
        atomic_write_bytes(out / "bench.json", json.dumps(res, indent=2).encode())
    lines = report(res)
    atomic_write_bytes(out / "bench.md", "\n".join(lines).encode())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
