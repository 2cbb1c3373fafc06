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
        if self.training:
            assert num_samples > 1  # as bnp's: its training step needs the number of z samples
            out.loss = half(self.w * k * (batch.y**2).mean())
            return out
        # as the reference in eval mode: per-point means over the context and the other targets
        ll = torch.distributions.Normal(0.0, self.w.abs()).log_prob(batch.y)[..., 0]  # [B, N]
        nc = batch.xc.shape[1]
        out.ctx_ll, out.tar_ll = ll[:, :nc].mean(), ll[:, nc:].mean()
        return out
'''


def _fake_reference(folder):
    (folder / "models").mkdir(parents=True)
    (folder / "utils").mkdir()
    (folder / "models" / "anp.py").write_text(FAKE_ANP)
    (folder / "utils" / "misc.py").write_text("def half(x):\n    return x / 2\n")
    (folder / "attrdict_shim.py").write_text("class AttrDict:\n    pass\n")


@pytest.fixture
def gp_step_time(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    import gp_step_time

    return gp_step_time


def test_the_reference_is_imported_from_its_folder_and_trained(tmp_path, gp_step_time):
    _fake_reference(tmp_path)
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


def test_bench_np_scores_the_reference_on_the_projects_tasks(tmp_path, monkeypatch):
    """``gp_regression.py --reference DIR``: the reference is trained by its own loop and scored
    in the same run, on the evaluation tasks of the project's model (the same exact-GP numbers)
    and per point: its score is the exact per-point mean of a known density on those tasks."""
    monkeypatch.syspath_prepend(str(BENCH))
    import gp_regression
    from reference import evaluate_reference

    from arnp_pyro.data.gp import GPTaskConfig, sample_gp_batch

    _fake_reference(tmp_path / "bnp")
    torch.set_num_threads(1)
    out = tmp_path / "out"
    args = ["--out", str(out), "--steps", "3", "--eval-batches", "2", "--samples", "2",
            "--kernels", "rbf,periodic", "--model-config",
            '{"hidden": [16], "decoder_hidden": [16], "latent_dim": 4}',
            "--reference", str(tmp_path / "bnp")]  # fmt: skip
    assert gp_regression.main(args) == 0
    res = __import__("json").loads((out / "gp_regression.json").read_text())["results"]
    ref, ours = res["reference anp (bnp)"], res["anp"]
    assert set(ref["kernels"]) == set(ours["kernels"]) == {"rbf", "periodic"}
    for k in ("rbf", "periodic"):
        assert ref["kernels"][k]["exact_gp"] == ours["kernels"][k]["exact_gp"]
    assert "reference anp (bnp)" in (out / "gp_regression.md").read_text()
    # the score by hand: N(0, |w|) on the same tasks (generator 10 000 + seed), per point
    w = 0.7  # a stand-in whose forward we know

    class Known(torch.nn.Module):
        def forward(self, batch, num_samples=None):
            ll = torch.distributions.Normal(0.0, w).log_prob(batch.y)[..., 0]
            nc = batch.xc.shape[1]
            return type("O", (), {"ctx_ll": ll[:, :nc].mean(), "tar_ll": ll[:, nc:].mean()})

    model = Known()
    got = evaluate_reference(model, "periodic", eval_batches=3, eval_samples=2, seed=0)
    gen = torch.Generator().manual_seed(10_000)
    tar = []
    for _ in range(3):
        b, hyp = sample_gp_batch(GPTaskConfig(kernel="periodic"), 16, gen)
        tar.append(torch.distributions.Normal(0.0, w).log_prob(b.yt[:, hyp["n_context"] :]))
    want = float(torch.cat([t.flatten() for t in tar]).mean())
    assert got["target_ll"] == pytest.approx(want, rel=1e-5)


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
