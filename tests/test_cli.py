"""The ``arnp`` command line: every subcommand is wired to the library."""

import json

import pandas as pd
import pytest
import torch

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
            "--device",  # the device path (cpu here; cuda or mps where present)
            "cpu",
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
                "predict",  # --data left out: the run's own data, from its config.json
                "--run",
                str(tmp_path / "arnp"),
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
    # a run whose config.json records no data set: refused, naming --data, before any work
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(tmp_path / "arnp", bare)
    c = json.loads((bare / "config.json").read_text())
    c.pop("data", None), c.pop("n_scenarios", None)
    (bare / "config.json").write_text(json.dumps(c))
    capsys.readouterr()
    assert main(["predict", "--run", str(bare), "--out", str(tmp_path / "p2.parquet")]) == 2
    err = capsys.readouterr().err
    assert "--data:" in err and "records no data set" in err
    assert not (tmp_path / "p2.parquet").exists()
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
    # a complete command: figures, its own title, the task settings, the report not on stdout
    report = (tmp_path / "ev" / "report.md").read_text()
    assert report.startswith("# arnp-pyro: evaluation report")
    assert "Task: 3.0 s of history (context), 4.0 s of horizon" in report
    figs = m["figures"]["causal"]
    assert "causal_error_vs_horizon.png" in figs and all(
        (tmp_path / "ev" / "figures" / f).stat().st_size > 0 for f in figs
    )
    # the PIT figures are drawn here too (in reproduce each model's job draws its own)
    assert {"causal_pit_ecdf_arnp.png", "causal_pit_ecdf_cv.png"} <= set(figs)
    out = capsys.readouterr().out
    assert "# arnp-pyro" not in out and "figures in figures/" in out
    assert "variance_scaled" in m["protocols"]["causal"]["models"]["arnp"]["calibration"]
    # without figures: the same paired comparison and intent summaries, no figure
    from arnp_pyro.experiments.evaluate_runs import evaluate_runs

    runs = [tmp_path / "arnp", tmp_path / "cv"]
    bare = evaluate_runs(runs, tmp_path / "data", tmp_path / "ev2", 4, figures=False)
    assert "figures" not in bare and not (tmp_path / "ev2" / "figures").exists()
    for key in ("paired_bootstrap", "paired_bootstrap_all", "intent"):
        assert key in m["protocols"]["causal"]
        assert (
            json.loads(json.dumps(bare["protocols"]["causal"][key]))
            == m["protocols"]["causal"][key]
        )


def test_outputs_have_ordinary_modes(tmp_path):
    import os
    import stat

    before = os.umask(0o022)
    try:
        assert (
            main(["simulate", "--n-scenarios", "3", "--out", str(tmp_path / "d"), "--quiet"]) == 0
        )
    finally:
        os.umask(before)
    mode = lambda p: stat.S_IMODE(p.stat().st_mode)  # noqa: E731
    assert mode(tmp_path / "d") == 0o755
    assert {mode(f) for f in (tmp_path / "d").iterdir()} == {0o644}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["predict", "--run", "{missing}", "--out", "{folder}"], "a folder is there"),
        (["evaluate", "--runs", "{missing}", "--data", "x", "--out", "{file}"], "a file is there"),
        (["reproduce", "--quick", "--out", "{file}"], "a file is there"),
        (["simulate", "--n-scenarios", "3", "--out", "{file}/sub"], "cannot be written"),
    ],
)
def test_output_paths_refused_before_any_work(tmp_path, capsys, argv, message):
    """Checked before anything is read: the run named does not even exist."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    where = {
        "missing": tmp_path / "no-run",
        "folder": tmp_path / "folder",
        "file": tmp_path / "file",
    }
    argv = [a.format(**where) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --out") and message in err and len(err.splitlines()) == 1


def test_debug_after_the_subcommand(tmp_path):
    from arnp_pyro.inference import CheckpointError

    with pytest.raises(CheckpointError, match="not a run directory"):
        main(["predict", "--run", str(tmp_path / "none"), "--out", str(tmp_path / "p"), "--debug"])
    assert main(["predict", "--run", str(tmp_path / "none"), "--out", str(tmp_path / "p")]) == 2


def test_bad_data_path_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "x.txt").write_text("nothing here\n")
    assert main(["stats", "--data", str(tmp_path / "x.txt")]) == 2
    assert "unknown format" in capsys.readouterr().err


def test_parser_builds():
    assert build_parser().prog == "arnp"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--model", "nosuch"], "invalid choice: 'nosuch'"),
        (["train", "--model", "arnp", "--steps", "-5"], "--steps: -5 is out of range"),
        (["train", "--model", "arnp", "--lr", "0"], "--lr: 0.0 is out of range"),
        (["train", "--model", "arnp", "--batch-size", "many"], "'many' is not a int"),
        (["reproduce", "--n-scenarios", "1"], "--n-scenarios: 1 is out of range"),
        (["simulate", "--n-scenarios", "0"], "--n-scenarios: 0 is out of range"),
        (["train", "--model", "arnp", "--device", "tpu"], "'tpu' is not a device"),
        (["reproduce", "--sim2real-model-config", "{latent: false}"], "is not JSON"),
        (["reproduce", "--sim2real-sim-config", "[1, 2]"], "is not a JSON object"),
        (["train", "--model", "arnp", "--model-config", "{hidden: 8}"], "is not JSON"),
        pytest.param(
            ["reproduce", "--device", "cuda"],
            "no CUDA device on this machine",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA"),
        ),
    ],
)
def test_bad_arguments_refused_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main([*argv, "--out", str(out)])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing was simulated or written


def test_errors_are_one_line_with_exit_status_2(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"model": "arnp"}')
    (run / "best.pt").write_bytes(b"not a checkpoint")
    assert main(["predict", "--run", str(run), "--out", str(tmp_path / "p.parquet")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "best.pt" in err and len(err.splitlines()) == 1
    from arnp_pyro.inference import CheckpointError

    with pytest.raises(CheckpointError, match="best.pt"):  # --debug: the exception itself
        main(["--debug", "predict", "--run", str(run), "--out", str(tmp_path / "p.parquet")])


def test_real_data_location_from_argument_or_environment(tmp_path, monkeypatch):
    from arnp_pyro.cli.options import real_folder

    monkeypatch.delenv("ARNP_DATA", raising=False)
    assert real_folder(None) is None  # no checkout-relative default
    (tmp_path / "ngsim_i80_lane_change_kinematics").mkdir()
    monkeypatch.setenv("ARNP_DATA", str(tmp_path))
    assert real_folder(None) == tmp_path / "ngsim_i80_lane_change_kinematics"
    with pytest.raises(FileNotFoundError, match="--real"):
        real_folder(str(tmp_path / "missing"))


def test_sim_to_real_settings_reach_the_reproduce_config(monkeypatch, tmp_path):
    import arnp_pyro.experiments.reproduce as rp

    seen = {}

    def fake(cfg, out_dir, progress=True):  # the settings the real job would get
        seen["cfg"] = cfg
        (tmp_path / "report.md").write_text("# report")
        return {"seconds": 0}

    monkeypatch.setattr(rp, "reproduce", fake)
    argv = ["reproduce", "--out", str(tmp_path), "--sim2real", "--sim2real-steps", "7",
            "--sim2real-model-config", '{"latent": false}',
            "--sim2real-sim-config", '{"p_abort": 0.0}',
            "--sim2real-fit-config", '{"lr_decay": 0.999}', "--quiet"]  # fmt: skip
    assert main(argv) == 0
    c = seen["cfg"]
    assert c.sim2real and c.sim2real_steps == 7
    assert c.sim2real_model_config == {"latent": False}
    assert c.sim2real_sim_config == {"p_abort": 0.0}
    assert c.sim2real_fit_config == {"lr_decay": 0.999}


def test_learning_curve_takes_a_data_set(monkeypatch, tmp_path):
    """``learning-curve --data PATH`` (the real-data curve of docs/cli.md) reaches the job."""
    import arnp_pyro.experiments.learning_curve as lc

    seen = {}

    def fake(cfg, out_dir, progress=True):
        seen["cfg"] = cfg
        (tmp_path / "learning_curve.md").write_text("# curve")
        return {"seconds": 0}

    monkeypatch.setattr(lc, "learning_curve", fake)
    argv = ["learning-curve", "--out", str(tmp_path), "--data", "sets/mona", "--sizes", "100,300",
            "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert seen["cfg"].data == "sets/mona" and seen["cfg"].sizes == (100, 300)


def test_simulate_takes_further_settings_as_json(tmp_path, capsys):
    out = tmp_path / "keeps"
    argv = ["simulate", "--n-scenarios", "3", "--out", str(out), "--quiet"]
    from arnp_pyro.data import ScenarioSet

    assert main([*argv, "--config", '{"keep_fraction": 1.0}']) == 0
    assert ScenarioSet.load(out).kind_counts() == {"keep": 3}
    capsys.readouterr()
    for bad, message in (('{"p_abrt": 0.0}', "p_abrt"), ('{"seed": 3}', "['seed']")):
        assert main([*argv, "--config", bad]) == 2
        err = capsys.readouterr().err
        assert "--config" in err and message in err


def test_simulate_stats_prints_the_deviation_from_constant_velocity(real_folder, capsys):
    """``arnp simulate --stats`` shows the 3 s deviation from constant velocity by phase and
    what the history leaves of it, and how changes go on after the crossing, beside the real
    I-80 sequences' when they are found."""
    argv = ["simulate", "--n-scenarios", "8", "--seed", "0", "--stats", "--quiet"]
    assert main(argv + ["--real", str(real_folder)]) == 0
    out = capsys.readouterr().out
    assert "abs. deviation from constant velocity at 3 s" in out
    rows = [ln for ln in out.splitlines() if ln.startswith("| crossing |")]
    assert [r.split("|")[2].strip() for r in rows] == ["simulated", "real"]
    assert float(rows[0].split("|")[-2]) > 0  # a K-S statistic against the real rows
    assert "real I-80: spread of the deviation the history leaves unexplained" in out
    (line,) = [ln for ln in out.splitlines() if ln.startswith("real I-80: the 3 s after")]
    assert "(128 changes): lateral speed reverses 0.070" in line  # 9 of the real I-80 changes
    seen = [ln for ln in out.splitlines() if ln.startswith("this set as the real files' reader")]
    assert len(seen) == 2 and "the 3 s after the crossing" in seen[1]


def test_one_name_for_the_simulated_scenario_count_and_the_old_spellings():
    """``n_scenarios`` everywhere (``--n-scenarios``; reproduce's ``--sim2real-n-scenarios``),
    the earlier spellings still parsed to it; a run folder written with ``sim_scenarios`` still
    names its data."""
    from arnp_pyro.cli import build_parser
    from arnp_pyro.inference.forecast import simulated_scenarios

    p = build_parser()
    train = ["train", "--model", "cv", "--out", "x"]
    assert p.parse_args([*train, "--n-scenarios", "12"]).n_scenarios == 12
    assert p.parse_args([*train, "--sim-scenarios", "13"]).n_scenarios == 13
    assert p.parse_args(train).n_scenarios == 300  # the hidden spelling leaves the default
    assert "--sim-scenarios" not in p._subparsers._group_actions[0].choices["train"].format_help()
    xs = ["cross-site", "--out", "x", "--sites", "sim:i80,sim:us101"]
    assert p.parse_args([*xs, "--n-scenarios", "24"]).n_scenarios == 24
    assert p.parse_args([*xs, "--n-sim", "25"]).n_scenarios == 25
    rep = ["reproduce", "--out", "x"]
    assert p.parse_args([*rep, "--sim2real-n-sim", "40"]).sim2real_n_scenarios == 40
    assert p.parse_args([*rep, "--sim2real-n-scenarios", "41"]).sim2real_n_scenarios == 41
    for name in ("study", "reproduce", "cross-site"):
        text = p._subparsers._group_actions[0].choices[name].format_help()
        assert "--n-scenarios" in text and "--n-sim" not in text  # the old name: read, not shown
    assert simulated_scenarios({"n_scenarios": 30}) == 30
    assert simulated_scenarios({"sim_scenarios": 31}) == 31  # written before the rename
    assert simulated_scenarios({"data": "x"}) == 0


def test_train_takes_its_options_and_ranges_from_the_settings(capsys):
    """``arnp train``'s training options are TrainSettings' fields, whose default, help and
    range are FitConfig's own (declared once); the command line refuses what FitConfig would."""
    import dataclasses

    from arnp_pyro.experiments.train import TrainSettings
    from arnp_pyro.inference.svi import FitConfig

    fit = {f.name: f for f in dataclasses.fields(FitConfig)}
    train = {f.name: f for f in dataclasses.fields(TrainSettings)}
    pairs = {"batch_size": "batch_size", "lr": "lr", "particles": "num_particles",
             "kl_anneal_steps": "kl_anneal_steps", "objective": "objective"}  # fmt: skip
    for ours, theirs in pairs.items():
        assert train[ours].default == fit[theirs].default
        assert train[ours].metadata["help"] == fit[theirs].metadata["help"]
    a = build_parser().parse_args(["train", "--model", "cv", "--out", "x"])
    s = TrainSettings(**{n: getattr(a, n) for n in a.fields})
    cfg = s.fit_config()
    assert (cfg.batch_size, cfg.lr, cfg.num_particles, cfg.objective) == (16, 1e-3, 8, "ml")
    for flag, bad in (("--particles", "0"), ("--kl-anneal-steps", "-1"), ("--batch-size", "0")):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["train", "--model", "cv", "--out", "x", flag, bad])
        assert "out of range" in capsys.readouterr().err
        with pytest.raises(ValueError, match="must be an integer"):  # FitConfig's own check
            FitConfig(**{fit_name(flag): int(bad)})


def fit_name(flag: str) -> str:
    return {"--particles": "num_particles"}.get(flag, flag[2:].replace("-", "_"))
