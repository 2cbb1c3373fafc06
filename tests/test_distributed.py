"""Data-parallel training: 2 CPU processes over gloo (torchrun) take the steps of one process on
the same global batch, and rank 0's run folder loads in a single process."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from arnp_pyro.cli import main
from arnp_pyro.inference import load_run
from arnp_pyro.inference.distributed import process_group

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"rnn_hidden": 8, "hidden": [16, 16], "decoder_hidden": [16]}
WORKER = """
import json, sys
import torch
torch.set_num_threads(1)
from arnp_pyro.data import TaskSet, simulate
from arnp_pyro.inference import FitConfig
from arnp_pyro.inference.distributed import fit_distributed, process_group
from arnp_pyro.models import build
s = simulate(n_scenarios=8, seed=3).with_split(seed=0)
m = build("rmin", SMALL, seed=0)
cfg = FitConfig(steps=12, batch_size=8, lr=3e-3, seed=0)
with process_group("gloo") as (rank, world):
    losses = fit_distributed(m, TaskSet(s.split("train")), cfg, run_dir=sys.argv[1])
if rank == 0:
    open(sys.argv[1] + "/losses.json", "w").write(json.dumps(losses))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(tmp_path, nproc: int) -> list[float]:
    worker = tmp_path / "ddp_worker.py"
    worker.write_text(WORKER.replace("SMALL", repr(SMALL)))
    out = tmp_path / f"run{nproc}"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    launch = ["-m", "torch.distributed.run", f"--nproc-per-node={nproc}", "--master-addr=127.0.0.1"]
    cmd = [sys.executable, *launch, f"--master-port={_free_port()}", str(worker), str(out)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "losses.json").read_text())


@pytest.mark.slow
def test_two_processes_follow_the_single_process_loss_trajectory(tmp_path):
    one = _launch(tmp_path, 1)
    two = _launch(tmp_path, 2)
    assert len(one) == len(two) == 12
    # RMIN has no latent variable: the same steps up to float rounding of the reductions
    assert max(abs(a - b) for a, b in zip(one, two, strict=True)) < 1e-4, (one, two)
    a, b = (load_run(tmp_path / f"run{n}", which="last")[0] for n in (1, 2))
    for (k, v), w in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.allclose(v, w, atol=1e-5), k


@pytest.fixture
def one_rank(monkeypatch):
    """The environment ``torchrun --nproc-per-node=1`` gives its one process."""
    for k, v in {"RANK": "0", "LOCAL_RANK": "0", "WORLD_SIZE": "1", "MASTER_ADDR": "127.0.0.1",
                 "MASTER_PORT": str(_free_port())}.items():  # fmt: skip
        monkeypatch.setenv(k, v)
    yield
    if dist.is_initialized():  # what a failing test left, so that the next one starts clean
        dist.destroy_process_group()


def test_the_process_group_is_left_when_its_block_ends_or_fails(one_rank):
    # a process that exits still in a gloo group can abort in gloo's teardown (SIGABRT,
    # "terminate called without an active exception"): the block must leave the group
    with process_group("gloo") as (rank, world):
        assert (rank, world) == (0, 1) and dist.is_initialized()
    assert not dist.is_initialized()
    with pytest.raises(RuntimeError, match="in the block"), process_group("gloo"):
        raise RuntimeError("in the block")
    assert not dist.is_initialized()


def test_a_group_joined_before_the_block_stays_the_callers(one_rank):
    dist.init_process_group("gloo")
    with process_group("gloo") as (rank, world):
        assert (rank, world) == (0, 1)
    assert dist.is_initialized()


def test_train_distributed_leaves_the_group_and_writes_the_run(one_rank, tmp_path, capsys):
    out = tmp_path / "run"
    small = json.dumps(SMALL)
    args = ["train", "--model", "rmin", "--distributed", "--sim-scenarios", "8", "--steps", "3",
            "--batch-size", "4", "--out", str(out), "--quiet", "--model-config", small]  # fmt: skip
    assert main(args) == 0
    assert not dist.is_initialized()
    assert json.loads(capsys.readouterr().out)["processes"] == 1
    assert len(load_run(out, which="last")[0].state_dict()) > 0
