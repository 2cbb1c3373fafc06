"""Faults injected into training and loading: kills, a full disk, crafted and foreign files."""

import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from arnp_pyro.data import TaskSet, files, simulate
from arnp_pyro.inference import CheckpointError, FitConfig, fit, load_run
from arnp_pyro.inference.checkpoint import FORMAT, load_checkpoint
from arnp_pyro.models import build

SMALL = {"rnn_hidden": 8, "hidden": [16, 16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}
ROOT = Path(__file__).resolve().parents[1]

# One training run, resumed when its folder has a checkpoint: the process the tests kill.
WORKER = """
import sys
from pathlib import Path
import torch
torch.set_num_threads(1)
from arnp_pyro.data import TaskSet, simulate
from arnp_pyro.inference import FitConfig, fit
from arnp_pyro.models import build
run = Path(sys.argv[1])
s = simulate(n_scenarios=8, seed=3).with_split(seed=0)
tr, va = TaskSet(s.split("train")), TaskSet(s.split("val"))
m = build("arnp", {SMALL!r}, seed=0)
cfg = FitConfig(steps=int(sys.argv[2]), batch_size=4, log_every=1, val_every=4, checkpoint_every=3,
                val_tasks=4, val_samples=2, kl_anneal_steps=4, seed=0, num_threads=1)
fit(m, tr, va, cfg, run_dir=run, resume=(run / "checkpoint.pt").exists(), progress=False)
print("done")
"""


def _worker(tmp_path: Path) -> Path:
    path = tmp_path / "worker.py"
    path.write_text(WORKER.replace("{SMALL!r}", repr(SMALL)))
    return path


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


def _log_steps(run: Path) -> int:
    p = run / "log.jsonl"
    return len(p.read_text().splitlines()) if p.exists() else 0


@pytest.mark.slow
def test_sigkill_at_random_steps_then_resume_equals_uninterrupted(tmp_path):
    worker, steps = _worker(tmp_path), 24
    full = tmp_path / "full"
    subprocess.run([sys.executable, worker, full, str(steps)], env=_env(), check=True)
    cut = tmp_path / "cut"
    rng = random.Random(int(os.environ.get("ARNP_KILL_SEED", "0")))  # other seeds: other steps
    kills = 0
    for target in sorted(rng.sample(range(2, steps - 2), 3)):
        p = subprocess.Popen([sys.executable, worker, cut, str(steps)], env=_env())
        deadline = time.time() + 120
        while _log_steps(cut) < target and p.poll() is None and time.time() < deadline:
            time.sleep(0.005)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            kills += 1
        p.wait()
    assert kills == 3  # each run was killed mid-training, not after it had finished
    subprocess.run([sys.executable, worker, cut, str(steps)], env=_env(), check=True)

    a, b = load_checkpoint(full / "checkpoint.pt"), load_checkpoint(cut / "checkpoint.pt")
    assert a["step"] == b["step"] == steps
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k
    hist = zip(b["history"], a["history"], strict=True)
    assert a["history"] == [{**h, "seconds": g["seconds"]} for h, g in hist]
    logs = [
        [json.loads(x) for x in (r / "log.jsonl").read_text().splitlines()] for r in (full, cut)
    ]
    assert [r["step"] for r in logs[1]] == list(range(1, steps + 1))  # no step logged twice
    assert [r["loss"] for r in logs[0]] == [r["loss"] for r in logs[1]]
    assert not list(cut.glob(".*.tmp"))
    load_run(cut)  # best.pt of the resumed run loads


@pytest.fixture(scope="module")
def tasks():
    s = simulate(n_scenarios=8, seed=3).with_split(seed=0)
    return TaskSet(s.split("train")), TaskSet(s.split("val"))


def _cfg(steps):
    return FitConfig(
        steps=steps, batch_size=4, log_every=3, val_every=6, checkpoint_every=6,
        val_tasks=4, val_samples=2, seed=0,
    )  # fmt: skip


def test_full_disk_keeps_the_last_good_checkpoint(tasks, tmp_path, monkeypatch):
    run = tmp_path / "run"
    fit(build("arnp", SMALL, seed=0), *tasks, _cfg(6), run_dir=run, progress=False)
    good = (run / "checkpoint.pt").read_bytes()
    real_fdopen = os.fdopen

    class FullDisk:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[: len(data) // 2])  # half of it lands, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    real_mkstemp, names = files.tempfile.mkstemp, {}

    def mkstemp(**kw):
        fd, name = real_mkstemp(**kw)
        names[fd] = name
        return fd, name

    def fdopen(fd, mode):  # only checkpoint writes meet the full disk
        fh = real_fdopen(fd, mode)
        return FullDisk(fh) if ".pt." in Path(names.get(fd, "")).name else fh

    monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(files.os, "fdopen", fdopen)
    with pytest.raises(OSError, match=r"could not write .*(checkpoint|best)\.pt .*No space left"):
        fit(build("arnp", SMALL, seed=0), *tasks, _cfg(12), run, resume=True, progress=False)
    monkeypatch.undo()
    assert (run / "checkpoint.pt").read_bytes() == good
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 6
    assert not list(run.glob(".*.tmp"))


def test_crafted_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "code_ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    bad = tmp_path / "best.pt"
    torch.save({"format": FORMAT, "format_version": 2, "payload": Payload()}, bad)
    with pytest.raises(CheckpointError, match=r"best\.pt: not a readable checkpoint"):
        load_checkpoint(bad)
    assert not marker.exists()
    torch.load(bad, weights_only=False)  # the file is truly hostile: unsafe loading runs it
    assert marker.exists()


def test_checkpoint_of_another_format_version_is_refused(tasks, tmp_path):
    run = tmp_path / "run"
    fit(build("arnp", SMALL, seed=0), *tasks, _cfg(6), run_dir=run, progress=False)
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    torch.save({**state, "format_version": 1}, run / "old.pt")
    with pytest.raises(CheckpointError, match="format version 1.*reads 2.*retrain"):
        load_checkpoint(run / "old.pt")
    torch.save({"state_dict": state["state_dict"]}, run / "bare.pt")
    with pytest.raises(CheckpointError, match="not an arnp-pyro checkpoint"):
        load_checkpoint(run / "bare.pt")


def test_fresh_start_in_an_old_run_folder_starts_a_new_log(tasks, tmp_path):
    run = tmp_path / "run"
    fit(build("arnp", SMALL, seed=0), *tasks, _cfg(6), run_dir=run, progress=False)
    fit(build("arnp", SMALL, seed=0), *tasks, _cfg(6), run_dir=run, progress=False)
    steps = [json.loads(x)["step"] for x in (run / "log.jsonl").read_text().splitlines()]
    assert steps == [3, 6]


REPRODUCE_WORKER = """
import sys
import torch
torch.set_num_threads(1)
from arnp_pyro.experiments.reproduce import ReproduceConfig, reproduce
cfg = ReproduceConfig(quick=True, n_scenarios=16, steps=40, models=("arnp", "cv"),
                      protocols=("causal",), data_efficiency=(), few_shot_points=(),
                      num_samples=4, eval_t0_step_s=2.0, threads=1, figures=False)
reproduce(cfg, sys.argv[1], progress=False)
"""


@pytest.mark.slow
def test_reproduce_killed_mid_training_resumes_to_the_same_numbers(tmp_path):
    worker = tmp_path / "reproduce_worker.py"
    worker.write_text(REPRODUCE_WORKER)
    full, cut = tmp_path / "full", tmp_path / "cut"
    subprocess.run([sys.executable, worker, full], env=_env(), check=True)
    p = subprocess.Popen([sys.executable, worker, cut], env=_env())
    log = cut / "runs" / "causal" / "arnp" / "log.jsonl"
    deadline = time.time() + 300
    while _log_steps(log.parent) < 3 and p.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert p.poll() is None, "the run finished before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (cut / "metrics.json").exists()
    subprocess.run([sys.executable, worker, cut], env=_env(), check=True)
    a, b = (json.loads((d / "metrics.json").read_text()) for d in (full, cut))
    for name in ("arnp", "cv"):
        ra, rb = (m["protocols"]["causal"]["models"][name] for m in (a, b))
        assert ra["per_horizon"] == rb["per_horizon"], name
    assert b["protocols"]["causal"]["models"]["arnp"]["training"]["reused"] is False
