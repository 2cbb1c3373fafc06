"""``arnp train --init-from RUN``: fine-tuning as a user path. The new run starts from the named
run's best weights and normaliser (its model config unless one is given), ``--train-only``
leaves every other part exactly as it was, the run folder records where it started, and a run
of another model or a part the model lacks is refused in one line before any work. And the
other way a run meets new data, ``arnp evaluate``: data that no run fits are refused in one
line."""

from __future__ import annotations

import json

import pytest
import torch

from arnp_pyro.cli import main
from arnp_pyro.inference.checkpoint import load_checkpoint

SMALL = '{"rnn_hidden": 16, "hidden": [32], "decoder_hidden": [32]}'


def _train(out, *extra, steps=20, seed=0):
    argv = ["train", "--model", "arnp", "--out", str(out), "--steps", str(steps), "--seed",
            str(seed), "--n-scenarios", "12", "--threads", "1", "--quiet", *extra]  # fmt: skip
    return main(argv)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("init") / "base"
    assert _train(out, "--model-config", SMALL) == 0
    return out


def _weights(run, name="best.pt"):
    return load_checkpoint(run / name)["state_dict"]


def test_train_only_the_decoder_leaves_the_rest_as_the_run_it_started_from(base, tmp_path):
    out = tmp_path / "ft"
    # another seed: built alone, its weights would differ from the base run's everywhere
    assert _train(out, "--init-from", str(base), "--train-only", "decoder", seed=3) == 0
    before, after = _weights(base), _weights(out, "checkpoint.pt")
    assert before.keys() == after.keys()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith("decoder.") for k in moved), sorted(moved)[:5]
    assert all(torch.equal(before[k], after[k]) for k in before if not k.startswith("decoder."))
    start, now = load_checkpoint(base / "best.pt"), load_checkpoint(out / "best.pt")
    assert now["normalizer"] == start["normalizer"]  # the pretrained normaliser is kept
    assert now["model_config"] == start["model_config"]  # its config, without --model-config
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["init_from"] == str(base) and cfg["train_only"] == ["decoder"]


def test_without_init_from_the_same_command_starts_elsewhere(base, tmp_path):
    """The mutant of the test above: a run not started from the base moves every part."""
    out = tmp_path / "fresh"
    assert _train(out, "--model-config", SMALL, "--train-only", "decoder", seed=3) == 0
    before, after = _weights(base), _weights(out, "checkpoint.pt")
    assert not torch.equal(before["phi.rnn.weight_ih_l0"], after["phi.rnn.weight_ih_l0"])
    assert json.loads((out / "config.json").read_text())["init_from"] is None


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--init-from", "{base}", "--train-only", "wheels"], "has no part ['wheels']"),
        (["--init-from", "{base}", "--model-config", '{"rnn_hidden": 8}'], "config differs"),
        (["--init-from", "{missing}"], "not a run directory"),
    ],
)
def test_a_start_that_cannot_be_is_refused_in_one_line(base, tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    names = {"{base}": str(base), "{missing}": str(tmp_path / "nope")}
    extra = [names.get(e, e) for e in extra]
    assert _train(out, *extra) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (out / "config.json").exists()  # nothing trained or written


def test_a_run_of_another_model_is_refused(base, tmp_path, capsys):
    argv = ["train", "--model", "anp", "--out", str(tmp_path / "x"), "--init-from", str(base),
            "--n-scenarios", "12", "--quiet"]  # fmt: skip
    assert main(argv) == 2
    assert "a run of 'arnp', not 'anp'" in capsys.readouterr().err


def test_evaluate_says_when_no_run_fits_the_data_and_writes_nothing(base, tmp_path, capsys):
    """Data whose scenarios are all shorter than a run's history and horizon (as MONA's Merge
    windows are for 3 s + 4 s): one line naming the data and the reason, no traceback, and no
    output folder; the same run on data it fits is evaluated (the control)."""
    import shutil

    from arnp_pyro.data import simulate

    data = tmp_path / "sim"
    simulate(n_scenarios=6, seed=1).save(data)
    long = tmp_path / "long"
    shutil.copytree(base, long)
    cfg = json.loads((long / "config.json").read_text())
    cfg["task_config"]["history_s"] = 60.0  # longer than any simulated scenario
    (long / "config.json").write_text(json.dumps(cfg))
    out = tmp_path / "ev"
    argv = ["evaluate", "--runs", str(long), "--data", str(data), "--out", str(out), "--split",
            "all", "--num-samples", "2"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "no run given fits these data" in err and "no scenario is long enough" in err
    assert "60.0 s of history and 4.0 s of horizon (the longest ego track is 20.0 s)" in err
    assert len(err.splitlines()) == 1 and not out.exists()
    argv[2] = str(base)
    assert main(argv) == 0 and (out / "report.md").exists()
