"""`arnp train` and its run folder: one writer (a second process is refused), a completed run
kept unless --force, every --out checked before any work, and SIGINT / SIGTERM saving a
checkpoint from which --resume gives the uninterrupted result, bit for bit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

SMALL = '{"rnn_hidden": 16, "hidden": [32], "decoder_hidden": [32]}'


def _train_args(out, steps=300, *extra):
    return [sys.executable, "-m", "arnp_pyro", "train", "--model", "arnp", "--out", str(out),
            "--steps", str(steps), "--n-scenarios", "12", "--threads", "1", "--quiet",
            "--model-config", SMALL, *extra]  # fmt: skip


def _run(args, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(args, capture_output=True, text=True, timeout=600, env=env, **kw)


def test_a_second_writer_is_refused(tmp_path):
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from arnp_pyro.inference.checkpoint import run_lock\n"
         f"with run_lock({str(run)!r}):\n    print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        t = time.time()
        r = _run(_train_args(run, 20))
        assert r.returncode == 2 and "another process is writing" in r.stderr
        assert time.time() - t < 30 and not (run / "config.json").exists()  # before any work
    finally:
        holder.kill()
        holder.wait()
    assert _run(_train_args(run, 20)).returncode == 0  # the lock went with its process


def test_completed_runs_and_bad_outs_are_refused_before_work(tmp_path):
    run = tmp_path / "run"
    assert _run(_train_args(run, 20)).returncode == 0
    assert (run / "best.pt").exists()  # 20 steps validate too: every run has best.pt
    again = _run(_train_args(run, 20))
    assert again.returncode == 2 and "a completed run is there" in again.stderr
    assert _run(_train_args(run, 20, "--force")).returncode == 0
    file = tmp_path / "file"
    file.write_text("x")
    r = _run(_train_args(file, 20))
    assert r.returncode == 2 and "a file is there" in r.stderr
    r = _run(_train_args(tmp_path / "new", 20, "--resume"))
    assert r.returncode == 2 and "no checkpoint.pt" in r.stderr


def _weights(run: Path) -> dict:
    from arnp_pyro.inference.checkpoint import load_checkpoint

    return load_checkpoint(run / "checkpoint.pt")["state_dict"]


def _log(run: Path) -> list[dict]:
    lines = (run / "log.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(x).items() if k != "seconds"} for x in lines]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The run that no signal cuts (the same for either signal)."""
    full = tmp_path_factory.mktemp("uninterrupted") / "full"
    assert _run(_train_args(full)).returncode == 0
    return full


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_saves_and_resume_gives_the_uninterrupted_run(tmp_path, sig, uninterrupted):
    from arnp_pyro.inference.checkpoint import load_checkpoint

    full = uninterrupted
    cut = tmp_path / "cut"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    p = subprocess.Popen(_train_args(cut), stderr=subprocess.PIPE, text=True, env=env)
    log = cut / "log.jsonl"
    deadline = time.time() + 300
    while not (log.exists() and log.read_text().strip()) and time.time() < deadline:
        time.sleep(0.05)  # the first record: training is under way
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err and "--resume" in err
    assert 0 < load_checkpoint(cut / "checkpoint.pt")["step"] < 300
    assert not json.loads((cut / "config.json").read_text()).get("completed")
    assert _run(_train_args(cut, 300, "--resume")).returncode == 0
    a, b = _weights(full), _weights(cut)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _log(full) == _log(cut)  # the same records, the loss of a cut log window included
