"""Registered models: ``REGISTRY[name](config)``; every one speaks the interface of
:mod:`arnp_pyro.models.base`."""

from dataclasses import fields

import torch

from .anp import ANP, ANPConfig
from .arnp import ARNP, ARNPBLR, ARNPBLRConfig, ARNPConfig
from .base import ForecastModel, config_from_dict
from .blr import BayesianLinearRegression, BLRConfig
from .ca import CAConfig, ConstantAcceleration
from .cv import ConstantVelocity, CVConfig
from .lstm import LSTMConfig, LSTMForecaster
from .neural_process import NP, NPConfig
from .rkhs import RKHSConfig, RKHSRegressor
from .rmin import RMIN, RMINConfig

REGISTRY = {
    m.name: m
    for m in (
        ARNP,
        ARNPBLR,
        ANP,
        NP,
        RMIN,
        LSTMForecaster,
        RKHSRegressor,
        BayesianLinearRegression,
        ConstantVelocity,
        ConstantAcceleration,
    )
}


def build(name: str, config: dict | None = None, seed: int | None = None) -> ForecastModel:
    """A model by registry name, from a config dict (the saved config's keys).

    ``seed`` fixes the initial weights (the global torch RNG is seeded before construction) and,
    in a config with a ``seed`` of its own (the closed forms': their subsample of the training
    tasks and their held-out scenarios), that seed too, unless ``config`` names one.
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown model {name!r}; registered: {sorted(REGISTRY)}")
    cls = REGISTRY[name]
    config = dict(config or {})
    if seed is not None and "seed" not in config and "seed" in _field_names(cls.config_cls):
        config["seed"] = seed
    cfg = config_from_dict(cls.config_cls, config)
    if seed is not None:
        torch.manual_seed(seed)
    return cls(cfg)


def _field_names(config_cls) -> set:
    return {f.name for f in fields(config_cls)}


__all__ = [
    "REGISTRY",
    "build",
    "ForecastModel",
    "config_from_dict",
    "ARNP",
    "ARNPConfig",
    "ARNPBLR",
    "ARNPBLRConfig",
    "ANP",
    "ANPConfig",
    "NP",
    "NPConfig",
    "RMIN",
    "RMINConfig",
    "LSTMForecaster",
    "LSTMConfig",
    "RKHSRegressor",
    "RKHSConfig",
    "BayesianLinearRegression",
    "BLRConfig",
    "ConstantVelocity",
    "CVConfig",
    "ConstantAcceleration",
    "CAConfig",
]
