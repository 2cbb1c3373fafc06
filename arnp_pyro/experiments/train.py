"""``arnp train``: one registered model trained on any data set (or the built-in simulator) into
a run folder. The settings are :class:`TrainSettings` (the training's own fields take their
help, default and range from :class:`~arnp_pyro.inference.svi.FitConfig`'s, declared once) and
the task's :class:`~arnp_pyro.data.tasks.TaskConfig`; the command line only parses them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from arnp_pyro.data import (
    ScenarioFolder,
    TaskConfig,
    TaskSet,
    detect_format,
    load_or_simulate,
    split_where_missing,
)
from arnp_pyro.data.scenario_set import split_labels
from arnp_pyro.inference.svi import FitConfig, FitResult, check_ranges, fit, fit_config_for

from .common import MAX_SCENARIOS, MAX_STEPS, THREADS_HELP, worker_threads

__all__ = ["TrainSettings", "train_run", "starting_point", "build_model", "TRAIN_TASK_FIELDS"]

#: the TaskConfig fields ``arnp train`` takes, with their help
TRAIN_TASK_FIELDS = {
    "protocol": "the task's protocol",
    "history_s": "seconds of history (context)",
    "horizon_s": "seconds of horizon (targets)",
    "window": "frames in each input window (L)",
    "stride": "downsampling: 1 = 10 Hz, 2 = 5 Hz",
    "moving_frame": "inputs in a frame moving at the ego's speed at t0",
}


def _of_fit(name: str, **metadata):
    """A field with FitConfig's default, help and range for ``name`` (``metadata`` over them)."""
    f = next(f for f in dataclasses.fields(FitConfig) if f.name == name)
    return field(default=f.default, metadata={**f.metadata, **metadata})


@dataclass
class TrainSettings:
    model: str = field(default="arnp", metadata={"help": "registry name", "required": True})
    data: str | None = field(
        default=None, metadata={"help": "any readable data set; default: simulate --n-scenarios"}
    )
    n_scenarios: int = field(
        default=300,
        metadata={
            "help": "simulated scenarios when --data is not given",
            "range": (3, MAX_SCENARIOS),
        },
    )
    seed: int = field(default=0, metadata={"help": "data, split and training seed"})
    steps: int = _of_fit("steps", range=(1, MAX_STEPS))  # a run trains at least one step
    batch_size: int = _of_fit("batch_size")
    lr: float = _of_fit("lr")
    objective: str = _of_fit("objective")
    particles: int = _of_fit("num_particles")
    kl_anneal_steps: int = _of_fit("kl_anneal_steps")
    patience: int | None = _of_fit("patience")
    model_config: dict | None = field(
        default=None,
        metadata={"help": "JSON object of model config overrides (with --init-from: its run's)"},
    )
    init_from: str | None = field(
        default=None,
        metadata={"help": "a run folder to start from: its best checkpoint's weights and "
                          "normaliser (the same model and model config)"},
    )  # fmt: skip
    train_only: tuple = field(
        default=(),
        metadata={"help": "train only these parts of the model (comma list, e.g. decoder); "
                          "default: all"},
    )  # fmt: skip
    lr_decay: float = _of_fit("lr_decay")
    threads: int | None = field(default=None, metadata={"help": THREADS_HELP, "range": (1, 1024)})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda, cuda:N or mps"})

    def __post_init__(self):
        check_ranges(self)

    def fit_config(self) -> FitConfig:
        """The run's FitConfig: about six validations and checkpoints, whatever the steps."""
        return fit_config_for(
            self.steps,
            self.seed,
            batch_size=self.batch_size,
            lr=self.lr,
            lr_decay=self.lr_decay,
            objective=self.objective,
            num_particles=self.particles,
            kl_anneal_steps=self.kl_anneal_steps,
            patience=self.patience,
        )

    def run_info(self, n_train: int, n_val: int) -> dict:
        """What the run folder records of its data, so that ``predict`` can find it again."""
        return {
            "data": self.data or f"simulate(n_scenarios={self.n_scenarios}, seed={self.seed})",
            "n_scenarios": None if self.data else self.n_scenarios,
            "seed": self.seed,
            "n_train": n_train,
            "n_val": n_val,
            "init_from": self.init_from,
            "train_only": list(self.train_only),
        }


def starting_point(s: TrainSettings):
    """The checkpoint state ``--init-from`` names (its best, else its last), checked before any
    work: a run folder of the same model. None without ``init_from``."""
    if s.init_from is None:
        return None
    from arnp_pyro.inference.checkpoint import load_run_state

    cfg, state = load_run_state(s.init_from)  # a clear error where it is not a run folder
    if cfg["model"] != s.model:
        raise ValueError(f"--init-from {s.init_from}: a run of {cfg['model']!r}, not {s.model!r}")
    return state


def build_model(s: TrainSettings, start):
    """The model to train: built from its settings, or from the starting run's config with its
    weights and normaliser; only the parts in ``s.train_only`` left trainable."""
    from arnp_pyro.inference.checkpoint import restore_model
    from arnp_pyro.models import build

    config = (
        s.model_config if s.model_config is not None or start is None else start["model_config"]
    )
    model = build(s.model, config or {}, seed=s.seed)
    if start is not None:
        restore_model(model, start)  # a config that differs is refused, naming the fields
    parts = dict(model.named_children())
    unknown = [p for p in s.train_only if p not in parts]
    if unknown:
        raise ValueError(f"--train-only: {model.name} has no part {unknown}; its parts: "
                         f"{', '.join(parts)}")  # fmt: skip
    if s.train_only:
        for name, part in parts.items():
            part.requires_grad_(name in s.train_only)
    return model


def _task_sets(s: TrainSettings, tc: TaskConfig) -> tuple[TaskSet, TaskSet]:
    folder = _saved_folder(s.data, s.seed)
    if folder is not None:  # read part by part: the tracks are never whole in memory
        return TaskSet(folder.split("train"), tc), TaskSet(folder.split("val"), tc)
    sset = load_or_simulate(s.data, s.n_scenarios, s.seed, progress=True)
    sset = split_where_missing(sset, s.seed, needs=("train", "val"))
    return TaskSet(sset.split("train"), tc), TaskSet(sset.split("val"), tc)


def _saved_folder(data, seed: int) -> ScenarioFolder | None:
    """``data`` as a :class:`ScenarioFolder` where it is a saved scenario set that either has a
    train and a val split or can be split from its scenarios table alone (by scenario, as
    :func:`~arnp_pyro.data.split_where_missing` splits it: no ``block`` column, whose split
    would also read the tracks); None otherwise (read in memory)."""
    if not data or detect_format(data) != "scenarios":
        return None
    folder = ScenarioFolder(data)
    sc = folder.scenarios
    if set(sc["split"]) >= {"train", "val"}:
        return folder
    if "block" in sc.columns:
        return None
    return folder.with_scenarios(sc.assign(split=split_labels(sc, seed=seed)))


def train_run(s: TrainSettings, tc: TaskConfig, out, resume: bool = False, force: bool = False,
              distributed: bool = False, progress: bool = True) -> dict:  # fmt: skip
    """Train ``s.model`` into ``out``: read (or simulate) the data, build the model on the
    device, fit (or, ``distributed``, data-parallel over the torchrun group). Returns the
    summary that ``arnp train`` prints; ``TrainingInterrupted`` passes through, the run saved."""
    import torch

    start = starting_point(s)  # before any work: the run it names is read and checked
    torch.set_num_threads(s.threads or worker_threads(1))  # as every job: 2, or the cores
    model = build_model(s, start)
    train, val = _task_sets(s, tc)
    model = model.to(s.device)  # fit follows the model
    cfg = s.fit_config()
    if distributed:
        from arnp_pyro.inference.distributed import fit_distributed, process_group

        with process_group() as (rank, world):
            losses = fit_distributed(model, train, cfg, run_dir=out)
        return {"run": str(out), "processes": world, "final_loss": losses[-1], "rank": rank}
    if force:  # nothing of the run trained again may be mistaken for the new one's
        for name in ("checkpoint.pt", "best.pt", "log.jsonl"):
            Path(out, name).unlink(missing_ok=True)
    r: FitResult = fit(model, train, val, cfg, run_dir=out, resume=resume, progress=progress,
                       run_info=s.run_info(len(train), len(val)))  # fmt: skip
    return {
        "run": str(out),
        "step": r.step,
        "best_val_nll": r.best_val_nll,
        "steps_per_second": round(r.steps_per_second, 2),
        "stopped_early": r.stopped_early,
    }
