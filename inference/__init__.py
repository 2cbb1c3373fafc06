"""Inference: SVI training, checkpoints, Predictive, log-likelihoods, metrics, diagnostics."""

from .checkpoint import CheckpointError, load_checkpoint, load_run, read_run_config
from .predict import Prediction, log_likelihood, mixture_draws, mixture_log_prob, predict
from .svi import FitConfig, FitResult, PerPointELBO, TrainingDiverged, fit, fit_residual_scale

__all__ = [
    "FitConfig",
    "FitResult",
    "PerPointELBO",
    "TrainingDiverged",
    "fit",
    "fit_residual_scale",
    "Prediction",
    "predict",
    "log_likelihood",
    "mixture_log_prob",
    "mixture_draws",
    "CheckpointError",
    "load_checkpoint",
    "load_run",
    "read_run_config",
]
