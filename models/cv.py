"""Constant velocity: the physics floor that every trajectory model must beat.

The ego keeps its velocity at t0 (both axes): ``y(t0 + tau) = v(t0) tau``. ``velocity='fit'``
estimates v by a least-squares line over the last ``fit_window_s`` of the context instead.
"""

from __future__ import annotations

from dataclasses import dataclass

from .physics import ExtrapolationModel

__all__ = ["CVConfig", "ConstantVelocity"]


@dataclass
class CVConfig:
    y_dim: int = 2
    velocity: str = "state"  # "state" (recorded velocity at t0) or "fit"
    fit_window_s: float = 0.5

    def __post_init__(self):
        if self.velocity not in ("state", "fit"):
            raise ValueError(f"velocity must be 'state' or 'fit', got {self.velocity!r}")


class ConstantVelocity(ExtrapolationModel):
    name = "cv"
    config_cls = CVConfig
    order = 1

    def __init__(self, config: CVConfig | None = None, **kwargs):
        super().__init__(config or CVConfig(**kwargs))
