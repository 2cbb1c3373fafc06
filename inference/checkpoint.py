"""Run directories and checkpoints.

A run directory holds ``config.json`` (model name and config, task config, fit config, data, seed:
the config saved beside each checkpoint), ``checkpoint.pt`` (the latest state), ``best.pt`` (the
best validation NLL) and ``log.jsonl``. Checkpoints are written atomically (a temporary file, then
a rename) and read with ``torch.load(..., weights_only=True)``: loading never runs code.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import torch

from arnp_pyro import __version__
from arnp_pyro.data.files import atomic_torch_save, atomic_write_bytes
from arnp_pyro.data.tasks import Normalizer, TaskConfig

__all__ = [
    "CheckpointError",
    "RunLocked",
    "run_lock",
    "save_checkpoint",
    "load_checkpoint",
    "write_run_config",
    "read_run_config",
    "load_run",
    "load_run_state",
    "current_fit_fields",
    "FORMAT",
]

FORMAT = "arnp-pyro-checkpoint"
# 2: residual/layer-norm attention blocks in the NP family (new weights, new config key)
FORMAT_VERSION = 2


class CheckpointError(ValueError):
    """A checkpoint is missing, damaged, or from another model or format version."""


class RunLocked(CheckpointError):
    """Another process is writing the run folder (:func:`run_lock`)."""


@contextmanager
def run_lock(run_dir: str | os.PathLike):
    """Hold ``run_dir/.lock`` (the OS's file lock, through ``filelock``) for the block, or raise
    :class:`RunLocked` at once if another process holds it: one writer per run folder. The OS
    lets go of it when the holder exits, killed or not."""
    from filelock import FileLock, Timeout

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = FileLock(run_dir / ".lock")
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise RunLocked(
            f"{run_dir}: another process is writing this run folder (it holds {run_dir}/.lock); "
            "wait for it to finish or choose another --out"
        ) from None
    try:
        yield
    finally:
        lock.release()


def save_checkpoint(path: str | os.PathLike, model, extra: dict) -> None:
    state = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "model": model.name,
        "model_config": model.config_dict(),
        "normalizer": None if model.normalizer is None else model.normalizer.as_dict(),
        "residual_scale": model.residual_scale,
        "state_dict": model.state_dict(),
        "closed_form": getattr(model, "closed_form_state", lambda: None)(),
        **extra,
    }
    atomic_torch_save(path, state)


def load_checkpoint(path: str | os.PathLike, expect_model: str | None = None) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({e})") from e
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an arnp-pyro checkpoint")
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {state.get('format_version')}, this version of "
            f"arnp-pyro reads {FORMAT_VERSION}; retrain the run (arnp train) with this version"
        )
    if expect_model is not None and state["model"] != expect_model:
        raise CheckpointError(
            f"{path}: checkpoint of model {state['model']!r}, expected {expect_model!r}"
        )
    return state


def restore_model(model, state: dict) -> None:
    """Load weights, normaliser and residual scale of a checkpoint into ``model``."""
    if state["model"] != model.name:
        raise CheckpointError(f"checkpoint of model {state['model']!r} given to {model.name!r}")
    now = model.config_dict()
    # a field added to the config after the checkpoint was written counts at its default
    saved = _with_later_defaults(state["model_config"], now, asdict(type(model.config)()))
    if saved != now:
        diff = {k: (saved.get(k), now.get(k)) for k in sorted(set(saved) | set(now))}
        diff = {k: v for k, v in diff.items() if v[0] != v[1]}
        raise CheckpointError(f"checkpoint config differs from the model's (saved, model): {diff}")
    try:
        model.load_state_dict(state["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint weights do not fit {model.name}: {e}") from e
    model.normalizer = Normalizer(**state["normalizer"]) if state["normalizer"] else None
    model.residual_scale = state["residual_scale"]
    if state.get("closed_form") is not None:
        model.load_closed_form_state(state["closed_form"])


def write_run_config(run_dir: str | os.PathLike, config: dict) -> None:
    atomic_write_bytes(Path(run_dir) / "config.json", json.dumps(config, indent=2).encode())


def read_run_config(run_dir: str | os.PathLike) -> dict:
    p = Path(run_dir) / "config.json"
    if not p.exists():
        raise CheckpointError(f"{run_dir}: not a run directory (no config.json)")
    return json.loads(p.read_text())  # data only: never executed


def load_run_state(run_dir: str | os.PathLike, which: str = "best") -> tuple[dict, dict]:
    """(run config, checkpoint state) of a run directory: ``best.pt`` where ``which`` is
    'best' and it exists, else ``checkpoint.pt``, of the model the run config names."""
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    name = "best.pt" if which == "best" and (run_dir / "best.pt").exists() else "checkpoint.pt"
    return cfg, load_checkpoint(run_dir / name, expect_model=cfg["model"])


def load_run(run_dir: str | os.PathLike, which: str = "best", device=None):
    """(model, TaskConfig, run config) of a run directory; ``which`` is 'best' or 'last'."""
    from arnp_pyro.models import build

    cfg, state = load_run_state(run_dir, which)
    model = build(cfg["model"], state["model_config"])
    restore_model(model, state)
    if device is not None:
        model.to(device)
    model.eval()
    return model, TaskConfig(**cfg["task_config"]), cfg


def _with_later_defaults(saved: dict | None, now: dict, defaults: dict) -> dict | None:
    """``saved`` completed with the fields added to a config after it was written, at their
    default values: such a field at its default is, by this project's rule, the behaviour from
    before it existed."""
    if saved is None:
        return None
    return {**{k: v for k, v in defaults.items() if k in now and k not in saved}, **saved}


#: fit settings saved under an earlier name -> their name now (a run folder keeps its name)
RENAMED_FIT_FIELDS = {"elbo": "objective"}


def current_fit_fields(saved: dict | None) -> dict | None:
    """A saved ``fit_config`` with the fields renamed since it was written under their names
    now, so that ``FitConfig(**current_fit_fields(saved))`` reads an old run."""
    if saved is None:
        return None
    return {RENAMED_FIT_FIELDS.get(k, k): v for k, v in saved.items()}


def matches_run(run_dir: str | os.PathLike, fit_config, task_config, model) -> bool:
    """Whether ``run_dir`` was written with these settings (fit, task and model config, compared
    as saved: JSON, so tuples are lists; a field newer than the run counts as its default);
    completion is a separate question."""
    cfg_file = Path(run_dir) / "config.json"
    if not cfg_file.exists():
        return False
    saved = json.loads(cfg_file.read_text())
    saved["fit_config"] = current_fit_fields(saved.get("fit_config"))
    cfgs = [fit_config, task_config, model.config]
    now = json.loads(json.dumps([asdict(fit_config), asdict(task_config), model.config_dict()]))
    defaults = json.loads(json.dumps([asdict(type(c)()) for c in cfgs]))
    keys = ("fit_config", "task_config", "model_config")
    return [
        _with_later_defaults(saved.get(k), n, d)
        for k, n, d in zip(keys, now, defaults, strict=True)
    ] == now


def completed_run(run_dir: str | os.PathLike, fit_config, task_config, model) -> bool:
    """A run of these settings that finished (``completed`` and a ``best.pt``)."""
    run_dir = Path(run_dir)
    return (
        matches_run(run_dir, fit_config, task_config, model)
        and bool(read_run_config(run_dir).get("completed"))
        and (run_dir / "best.pt").exists()
    )
