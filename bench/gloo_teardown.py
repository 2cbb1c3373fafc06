"""How often a two-rank gloo process aborts at exit, leaving its process group or not.

Each run starts two processes that join a gloo group through ``process_group``, all-reduce 20
times, meet at a barrier and exit: ``--leave`` at the end of the ``with`` block (what the library
does), ``--stay`` without leaving the group (the block's exit skipped), as the training script
of ``tests/test_distributed.py`` did before 2026-12-24. A process that aborts in gloo's teardown
exits with SIGABRT (-6) and prints "terminate called without an active exception"
(pytorch/pytorch#190489). Prints the count of such exits over ``--runs`` runs.

    python bench/gloo_teardown.py --stay --runs 100
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

from tqdm.auto import tqdm

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import sys
import torch
import torch.distributed as dist
from arnp_pyro.inference.distributed import process_group
torch.set_num_threads(1)
block = process_group("gloo")
block.__enter__()
x = torch.ones(1000)
for _ in range(20):
    dist.all_reduce(x)
dist.barrier()
if sys.argv[1] == "leave":
    block.__exit__(None, None, None)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_run(leave: bool) -> list[tuple[int, bool]]:
    """The (exit status, printed "terminate called") of each rank of one run."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "WORLD_SIZE": "2",
           "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(_free_port())}  # fmt: skip
    cmd = [sys.executable, "-c", CHILD, "leave" if leave else "stay"]
    ranks = [
        subprocess.Popen(cmd, env={**env, "RANK": str(r)}, stderr=subprocess.PIPE, text=True)
        for r in range(2)
    ]
    errs = [p.communicate(timeout=120)[1] for p in ranks]  # then each rank has its status
    return [(p.returncode, "terminate called" in e) for p, e in zip(ranks, errs, strict=True)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--leave", action="store_true", help="leave the group before exiting")
    mode.add_argument("--stay", action="store_true", help="exit still in the group")
    ap.add_argument("--runs", type=int, default=100)
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs: {a.runs} is not a positive number of runs")
    exits = Counter()
    for _ in tqdm(range(a.runs), desc="two-rank runs", unit="run"):
        exits.update(one_run(a.leave))
    failed = sum(n for (code, _), n in exits.items() if code)
    print(f"{'leave' if a.leave else 'stay'}: {a.runs} runs, {failed} of {2 * a.runs} processes "
          f"failed; (exit status, 'terminate called') -> count: {dict(exits)}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
