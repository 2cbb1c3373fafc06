import os
from pathlib import Path

import pyro
import pytest
import torch

torch.set_num_threads(int(os.environ.get("ARNP_TEST_THREADS", "2")))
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


@pytest.fixture(scope="session")
def small_sim():
    from arnp_pyro.data import simulate

    return simulate(n_scenarios=12, seed=7)


@pytest.fixture
def real_folder():
    if not (REAL_DATA / "leftlc_i80.csv").exists():
        pytest.skip(f"real I-80 data not found at {REAL_DATA}")
    return REAL_DATA
