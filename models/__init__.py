"""Registered models: ``REGISTRY[name](config)``; every one speaks the interface of
:mod:`arnp_pyro.models.base`."""

import torch

from .anp import ANP, ANPConfig
from .arnp import ARNP, ARNPConfig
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

    ``seed`` fixes the initial weights (the global torch RNG is seeded before construction).
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown model {name!r}; registered: {sorted(REGISTRY)}")
    cls = REGISTRY[name]
    cfg = config_from_dict(cls.config_cls, config or {})
    if seed is not None:
        torch.manual_seed(seed)
    return cls(cfg)


__all__ = [
    "REGISTRY",
    "build",
    "ForecastModel",
    "config_from_dict",
    "ARNP",
    "ARNPConfig",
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
