"""An imported set carried through ``arnp train`` (a tiny ARNP, 10 steps) and ``arnp evaluate``:
the end of every reader's end-to-end test."""

import json

from arnp_pyro.cli import main

#: a model small enough that ten steps take a second
TINY = {"rnn_hidden": 8, "hidden": [16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}


def train_and_evaluate(data, tmp_path) -> dict:
    """The ``metrics.json`` of a tiny ARNP trained on ``data`` and evaluated on all of it."""
    run, ev = tmp_path / "run", tmp_path / "ev"
    assert main(["train", "--model", "arnp", "--data", str(data), "--steps", "10", "--out",
                 str(run), "--model-config", json.dumps(TINY), "--quiet"]) == 0  # fmt: skip
    assert main(["evaluate", "--runs", str(run), "--data", str(data), "--out", str(ev),
                 "--split", "all", "--num-samples", "4"]) == 0  # fmt: skip
    return json.loads((ev / "metrics.json").read_text())
