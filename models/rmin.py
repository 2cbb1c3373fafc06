"""RMIN: the Recurrent Meta Induction Network (Dong, Chen & Dolan, ICRA 2019).

The recurrent window encoder followed by a conditional neural process: a deterministic path with
mean aggregation and no latent z. Trained with MSE as in the paper (``likelihood='mse'``; its
predictive spread is then the residual rule of :mod:`arnp_pyro.models.base`), or with a Gaussian
likelihood (``likelihood='gaussian'``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ._np_core import NeuralProcessFamily, NPFamilyConfig

__all__ = ["RMINConfig", "RMIN"]


@dataclass
class RMINConfig(NPFamilyConfig):
    recurrent: bool = True
    latent: bool = False
    deterministic: str | None = "uniform"
    likelihood: str = "mse"


class RMIN(NeuralProcessFamily):
    name = "rmin"
    config_cls = RMINConfig
