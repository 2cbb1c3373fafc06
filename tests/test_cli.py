"""The ``arnp`` command line: every subcommand is wired to the library."""

import json

import pandas as pd
import pytest

from arnp_pyro.cli import build_parser, main


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("simulate", "ngsim", "stats", "train", "predict", "reproduce", "evaluate"):
        assert cmd in out


def test_simulate_train_predict_evaluate(tmp_path, capsys):
    assert (
        main(
            [
                "simulate",
                "--n-scenarios",
                "14",
                "--seed",
                "2",
                "--out",
                str(tmp_path / "data"),
                "--quiet",
            ]
        )
        == 0
    )
    for model in ("arnp", "cv"):
        args = [
            "train",
            "--model",
            model,
            "--data",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / model),
            "--steps",
            "6",
            "--batch-size",
            "4",
            "--quiet",
            "--model-config",
            json.dumps(
                {
                    "rnn_hidden": 8,
                    "hidden": [16, 16],
                    "decoder_hidden": [16],
                    "latent_dim": 4,
                    "n_heads": 2,
                }
            )
            if model == "arnp"
            else "{}",
        ]
        assert main(args) == 0
    out = capsys.readouterr().out
    assert '"step": 6' in out
    assert (
        main(
            [
                "train",
                "--model",
                "arnp",
                "--data",
                str(tmp_path / "data"),
                "--out",
                str(tmp_path / "arnp"),
                "--steps",
                "8",
                "--batch-size",
                "4",
                "--quiet",
                "--resume",
                "--model-config",
                json.dumps(
                    {
                        "rnn_hidden": 8,
                        "hidden": [16, 16],
                        "decoder_hidden": [16],
                        "latent_dim": 4,
                        "n_heads": 2,
                    }
                ),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "predict",
                "--run",
                str(tmp_path / "arnp"),
                "--data",
                str(tmp_path / "data"),
                "--out",
                str(tmp_path / "pred.parquet"),
                "--samples",
                "4",
            ]
        )
        == 0
    )
    df = pd.read_parquet(tmp_path / "pred.parquet")
    assert {"lat_mean", "lat_std", "lat_true", "loglik"} <= set(df.columns) and len(df) > 100
    assert (
        main(
            [
                "evaluate",
                "--runs",
                str(tmp_path / "arnp"),
                str(tmp_path / "cv"),
                "--data",
                str(tmp_path / "data"),
                "--out",
                str(tmp_path / "ev"),
                "--samples",
                "4",
            ]
        )
        == 0
    )
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert set(m["protocols"]["causal"]["models"]) == {"arnp", "cv"}


def test_bad_data_path_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "x.txt").write_text("nothing here\n")
    assert main(["stats", "--data", str(tmp_path / "x.txt")]) == 2
    assert "unknown format" in capsys.readouterr().err


def test_parser_builds():
    assert build_parser().prog == "arnp"
