"""The model and job commands of ``arnp``: train, reproduce, study, cross-site, evaluate,
predict. Each job's options are generated from its settings dataclass
(:func:`~arnp_pyro.cli.options.add_settings`); a command only builds the settings and calls the
library."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .options import (
    HelpFormatter,
    add_settings,
    check_out,
    model_names,
    settings_from,
)


def check_run_out(out, resume: bool, force: bool) -> None:
    """Refuse, before any work, an ``--out`` that cannot take this run: a file, a folder that
    cannot be written, a run another process is writing, a completed run (without ``--force``
    or ``--resume``), or ``--resume`` where there is no checkpoint."""
    from arnp_pyro.inference.checkpoint import read_run_config, run_lock

    p = Path(out)
    check_out(p, "--out", "folder")
    if resume and not (p / "checkpoint.pt").exists():
        raise ValueError(f"--resume: {p} holds no checkpoint.pt; train without --resume")
    if p.exists():
        with run_lock(p):  # RunLocked when another process is writing it
            pass
    if not (resume or force) and (p / "config.json").exists():
        try:
            done = bool(read_run_config(p).get("completed"))
        except (ValueError, OSError):
            done = False
        if done:
            raise ValueError(
                f"--out {p}: a completed run is there; --force trains it again (its files are "
                "replaced), --resume continues it"
            )


def cmd_train(a) -> int:
    from arnp_pyro.data import TaskConfig
    from arnp_pyro.experiments.train import TrainSettings, train_run
    from arnp_pyro.inference.svi import TrainingInterrupted

    check_run_out(a.out, a.resume, a.force)
    s, tc = settings_from(a, TrainSettings, a.fields), settings_from(a, TaskConfig, a.task_fields)
    try:
        res = train_run(s, tc, a.out, a.resume, a.force, a.distributed, progress=not a.quiet)
    except TrainingInterrupted as e:
        print(
            f"interrupted ({e}): saved {a.out}/checkpoint.pt and its log; continue with the "
            "same command and --resume",
            file=sys.stderr,
        )
        return 128 + e.signum
    if res.pop("rank", 0) == 0:
        print(json.dumps(res, indent=None if a.distributed else 2))
    return 0


def _say_written(out, m: dict) -> None:
    """The closing line of ``reproduce`` and ``evaluate``: what was written, in how long."""
    n = sum(len(v) for v in m.get("figures", {}).values())
    print(f"wrote {out}/report.md, metrics.json and {n} figures in figures/ in {m['seconds']} s")


def cmd_reproduce(a) -> int:
    from arnp_pyro.experiments import reproduce as job

    cfg = settings_from(a, job.ReproduceConfig, a.fields)
    m = job.reproduce(cfg, a.out, progress=not a.quiet)
    print(Path(a.out, "report.md").read_text())
    _say_written(a.out, m)
    return 0


def cmd_study(a) -> int:
    from arnp_pyro.experiments.study import StudyConfig, study

    doc = study(settings_from(a, StudyConfig, a.fields), a.out, progress=not a.quiet)
    print(Path(a.out, "study.md").read_text())
    print(f"wrote {a.out}/study.md, study.json and tuned.json in {doc['seconds']} s")
    return 0


def cmd_learning_curve(a) -> int:
    from arnp_pyro.experiments.learning_curve import LearningCurveConfig, learning_curve

    cfg = settings_from(a, LearningCurveConfig, a.fields)
    doc = learning_curve(cfg, a.out, progress=not a.quiet)
    print(Path(a.out, "learning_curve.md").read_text())
    print(f"wrote {a.out}/learning_curve.md, .png and .json in {doc['seconds']} s")
    return 0


def _site_job(a, cls, job, name: str) -> int:
    """A job over sites (``cross-site``, ``transfer``): its settings from ``a``, its report
    ``OUT/NAME.md`` printed."""
    import torch

    from arnp_pyro.experiments.common import worker_threads

    torch.set_num_threads(a.threads or worker_threads(1))
    doc = job(settings_from(a, cls, a.fields), a.out, progress=not a.quiet)
    print(Path(a.out, f"{name}.md").read_text())
    print(f"wrote {a.out}/{name}.md and {name}.json in {doc['seconds']} s")
    return 0


def cmd_cross_site(a) -> int:
    from arnp_pyro.experiments.cross_site import CrossSiteConfig, cross_site

    return _site_job(a, CrossSiteConfig, cross_site, "cross_site")


def cmd_transfer(a) -> int:
    from arnp_pyro.experiments.transfer import TransferConfig, transfer

    return _site_job(a, TransferConfig, transfer, "transfer")


def cmd_evaluate(a) -> int:
    from arnp_pyro.experiments.evaluate_runs import evaluate_runs

    m = evaluate_runs(a.runs, a.data, a.out, a.num_samples, a.seed, a.split, device=a.device)
    if a.print:
        print(Path(a.out, "report.md").read_text())
    _say_written(a.out, m)
    return 0


def cmd_predict(a) -> int:
    import io

    import pandas as pd

    from arnp_pyro.data.files import atomic_write_bytes
    from arnp_pyro.inference import Prediction, log_likelihood, predict
    from arnp_pyro.inference.forecast import load_run, simulated_scenarios

    run = load_run(a.run, device=a.device)
    cfg = run.run_config  # without --data: the run's own data (simulated again from its seed)
    if not (a.data or cfg.get("data") or simulated_scenarios(cfg)):
        raise ValueError(f"--data: {a.run}/config.json records no data set; name one")
    model, tasks = run.model, run.tasks(a.data, a.split, progress=True)
    rows = []
    for i in range(0, len(tasks.eval_pairs), 256):
        b = tasks.batch(tasks.eval_pairs[i : i + 256])
        p = predict(model, b, a.num_samples, seed=a.seed + i)
        ll = log_likelihood(model, b, prediction=p).cpu()
        p = Prediction(p.samples.cpu(), p.loc.cpu(), p.scale.cpu(), p.mask.cpu())
        B, Nt = b.mask_t.shape
        for j in range(B):
            m = b.mask_t[j]
            rows.append(
                pd.DataFrame(
                    {
                        "scenario_id": b.scenario[j],
                        "t0": float(b.t0[j]),
                        "lead": b.lead[j][m].numpy(),
                        "lat_mean": p.mean[j, m, 0].numpy(),
                        "lon_mean": p.mean[j, m, 1].numpy(),
                        "lat_std": p.std[j, m, 0].numpy(),
                        "lon_std": p.std[j, m, 1].numpy(),
                        "lat_true": b.yt[j, m, 0].numpy(),
                        "lon_true": b.yt[j, m, 1].numpy(),
                        "loglik": ll[j, m].numpy(),
                    }
                )
            )
    df = pd.concat(rows, ignore_index=True)
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    atomic_write_bytes(a.out, buf.getvalue())
    print(
        f"wrote {len(df)} predictions ({len(tasks.eval_pairs)} tasks) to {a.out}; "
        f"mean NLL {-df['loglik'].mean():.3f} nats/point"
    )
    return 0


def _add_train(sub) -> None:
    from arnp_pyro.data import TaskConfig
    from arnp_pyro.data.tasks import PROTOCOLS
    from arnp_pyro.experiments.train import TRAIN_TASK_FIELDS, TrainSettings

    t = sub.add_parser(
        "train", help="train a registered model into a run directory", formatter_class=HelpFormatter
    )
    t.add_argument("--out", required=True, help="run directory")
    fields = add_settings(t, TrainSettings, choices={"model": model_names()})
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    t.add_argument(
        "--force", action="store_true", help="train again into OUT where a completed run is"
    )
    t.add_argument(
        "--distributed",
        action="store_true",
        help="data-parallel over the torchrun process group (launch with torchrun; "
        "rank 0 writes OUT; no validation or resumption)",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    task = add_settings(t, TaskConfig, only=tuple(TRAIN_TASK_FIELDS), helps=TRAIN_TASK_FIELDS,
                        choices={"protocol": PROTOCOLS})  # fmt: skip
    t.set_defaults(func=cmd_train, fields=fields, task_fields=task)


def _add_jobs(sub) -> None:
    from arnp_pyro.data.tasks import PROTOCOLS
    from arnp_pyro.experiments.cross_site import CrossSiteConfig
    from arnp_pyro.experiments.learning_curve import LearningCurveConfig
    from arnp_pyro.experiments.reproduce import ReproduceConfig
    from arnp_pyro.experiments.study import StudyConfig
    from arnp_pyro.experiments.transfer import TransferConfig

    for name, cls, text, func, out, over in (
        (
            "reproduce",
            ReproduceConfig,
            "the main job: train and compare every model",
            cmd_reproduce,
            "output folder (reuses finished runs)",
            {},
        ),
        (
            "study",
            StudyConfig,
            "equal tuning (Optuna), seeds with intervals and ARNP ablations",
            cmd_study,
            "study folder (resumes what is there)",
            {"protocol": PROTOCOLS},
        ),
        (
            "cross-site",
            CrossSiteConfig,
            "train on one site, test on another (every pair)",
            cmd_cross_site,
            "output folder (reuses finished runs)",
            {"protocol": ("causal", "causal-ego")},
        ),
        (
            "learning-curve",
            LearningCurveConfig,
            "each model against the size of its training set, simulated or from --data (resumable)",
            cmd_learning_curve,
            "output folder (resumes what is there)",
            {"protocol": ("causal", "causal-ego")},
        ),
        (
            "transfer",
            TransferConfig,
            "a real site (--data): trained on it, on the simulator fitted to it, and fine-tuned",
            cmd_transfer,
            "output folder (resumes what is there)",
            {},
        ),
    ):
        p = sub.add_parser(name, help=text, formatter_class=HelpFormatter)
        p.add_argument("--out", required=True, help=out)
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        skip = ("ablations",) if cls is StudyConfig else ()
        if cls is CrossSiteConfig:
            skip = ("data",)  # its data are the sites
        if cls is TransferConfig:
            skip = ("tuned",)  # it trains every model with its defaults
        fields = add_settings(p, cls, skip=skip, choices=over)
        p.set_defaults(func=func, fields=fields)


def _add_evaluate_predict(sub) -> None:
    from arnp_pyro.experiments.common import SamplingSettings

    ev = sub.add_parser(
        "evaluate", help="evaluate trained runs on any data set", formatter_class=HelpFormatter
    )
    ev.add_argument("--runs", nargs="+", required=True, help="run directories")
    ev.add_argument("--data", required=True, help="any readable data set")
    ev.add_argument("--out", required=True, help="output folder")
    ev.add_argument("--print", action="store_true", help="print the report on stdout too")
    ev.set_defaults(func=cmd_evaluate, fields=add_settings(ev, SamplingSettings))

    pr = sub.add_parser("predict", help="predict with a trained run", formatter_class=HelpFormatter)
    pr.add_argument("--run", required=True, help="run directory")
    pr.add_argument("--data", help="data set (default: the run's own data, test split)")
    pr.add_argument("--out", required=True, help="Parquet file of predictions")
    pr.set_defaults(func=cmd_predict, fields=add_settings(pr, SamplingSettings))


def add_job_parsers(sub) -> None:
    """``train``, ``reproduce``, ``study``, ``cross-site``, ``learning-curve``, ``transfer``,
    ``evaluate`` and ``predict``."""
    _add_train(sub)
    _add_jobs(sub)
    _add_evaluate_predict(sub)
