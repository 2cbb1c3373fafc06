"""``bench/gp_step_time.py --reference``: the reference ANP is imported from the folder given
(its modules ``models`` and ``utils`` taken from there and removed again) and trained by its own
loop on the benchmark's batches; a folder without ``models/anp.py`` is refused in one line."""

import sys
import types
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "bench"

FAKE_ANP = '''
import torch
from attrdict_shim import AttrDict  # a top-level module of its own folder, as bnp's attrdict
from utils.misc import half


class ANP(torch.nn.Module):
    """A stand-in with the reference's interface: forward(batch, num_samples).loss."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(1))

    def forward(self, batch, num_samples=None):
        assert batch.xc.dim() == 3 and batch.x.shape[1] >= batch.xc.shape[1]  # [B, N, 1]
        assert torch.equal(batch.x[:, : batch.xc.shape[1]], batch.xc)  # the context first
        k = num_samples or 1
        out = AttrDict()
        out.loss = half(self.w * k * (batch.y**2).mean())
        return out
'''


@pytest.fixture
def gp_step_time(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    import gp_step_time

    return gp_step_time


def test_the_reference_is_imported_from_its_folder_and_trained(tmp_path, gp_step_time):
    (tmp_path / "models").mkdir()
    (tmp_path / "utils").mkdir()
    (tmp_path / "models" / "anp.py").write_text(FAKE_ANP)
    (tmp_path / "utils" / "misc.py").write_text("def half(x):\n    return x / 2\n")
    (tmp_path / "attrdict_shim.py").write_text("class AttrDict:\n    pass\n")
    before = {k for k in sys.modules if k.split(".")[0] in ("models", "utils")}
    cls = gp_step_time.load_reference(tmp_path)
    # this repository has a models/anp.py of its own: the class must be the folder's
    assert cls.__name__ == "ANP" and Path(cls.__init__.__code__.co_filename).parent == (
        tmp_path / "models"
    )
    after = {k for k in sys.modules if k.split(".")[0] in ("models", "utils")}
    assert after == before  # nothing of the reference's is left to shadow another import
    assert str(tmp_path) not in sys.path
    torch.set_num_threads(1)
    block = gp_step_time.reference_stepper(cls, 4)
    block(3)  # three of its own Adam steps on the benchmark's batches, without an error


def test_a_folder_without_the_reference_is_refused(tmp_path, gp_step_time):
    with pytest.raises(SystemExit, match="no models/anp.py"):
        gp_step_time.load_reference(tmp_path)


def test_blocks_are_timed_in_turn_and_each_ratio_is_against_the_next_block(monkeypatch):
    """The variants run their blocks interleaved (a, b, a, b, ...) after a warm-up each, each
    block's ms is per step, and a ratio divides each of ours by the block of theirs run just
    after it."""
    monkeypatch.syspath_prepend(str(BENCH))
    import steps

    calls, clock = [], [0.0]  # a clock that the blocks move: 1 s a step for a, 3 s for b
    monkeypatch.setattr(steps, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))

    def stepper(name, seconds):
        def block(n):
            calls.append((name, n))
            clock[0] += seconds * n

        return block

    blocks = {"a": stepper("a", 1.0), "b": stepper("b", 3.0)}
    med, ms = steps.interleaved_ms(blocks, block=4, repeats=3, warmup=2)
    assert calls == [("a", 2), ("b", 2)] + [("a", 4), ("b", 4)] * 3
    assert ms == {"a": [1000.0] * 3, "b": [3000.0] * 3}  # ms per step, not per block
    assert med == {"a": 1000.0, "b": 3000.0}
    r = steps.block_ratios([2.0, 6.0, 3.0], [1.0, 2.0, 3.0])
    assert r == {"ratios": [2.0, 3.0, 1.0], "median": 2.0, "min": 1.0, "max": 3.0}
    with pytest.raises(ValueError):  # blocks that do not pair up
        steps.block_ratios([1.0, 2.0], [1.0])
