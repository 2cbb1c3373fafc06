"""Constant acceleration: a quadratic fitted to the last ``fit_window_s`` of the ego offsets."""

from __future__ import annotations

from dataclasses import dataclass

from .physics import ExtrapolationModel

__all__ = ["CAConfig", "ConstantAcceleration"]


@dataclass
class CAConfig:
    y_dim: int = 2
    velocity: str = "fit"
    fit_window_s: float = 1.0


class ConstantAcceleration(ExtrapolationModel):
    name = "ca"
    config_cls = CAConfig
    order = 2

    def __init__(self, config: CAConfig | None = None, **kwargs):
        super().__init__(config or CAConfig(**kwargs))
