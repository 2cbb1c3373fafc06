import os
from pathlib import Path

import pyro
import pytest
import torch

# Torch threads per test process: the cores shared among pytest-xdist's workers (`make test`
# runs two), at most 2; ARNP_TEST_THREADS overrides. Exported for what the tests start: the
# notebooks' kernels read ARNP_THREADS, subprocesses OMP_NUM_THREADS.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_SHARE = max(1, min(2, (os.cpu_count() or 1) // _WORKERS))
THREADS = int(os.environ.get("ARNP_TEST_THREADS", _SHARE))
torch.set_num_threads(THREADS)
os.environ["ARNP_THREADS"] = os.environ["OMP_NUM_THREADS"] = str(THREADS)
os.environ.setdefault("MPLBACKEND", "Agg")

REAL_DATA = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "ngsim_i80_lane_change_kinematics"
)


@pytest.fixture(autouse=True)
def _pyro_state():
    pyro.clear_param_store()
    pyro.enable_validation(True)
    pyro.set_rng_seed(0)
    yield
    pyro.clear_param_store()
    if torch.get_num_threads() != THREADS:  # an entry point the test ran set its own
        torch.set_num_threads(THREADS)


@pytest.fixture(scope="session")
def small_sim():
    from arnp_pyro.data import simulate

    return simulate(n_scenarios=12, seed=7)


@pytest.fixture
def real_folder():
    if not (REAL_DATA / "leftlc_i80.csv").exists():
        pytest.skip(f"real I-80 data not found at {REAL_DATA}")
    return REAL_DATA
