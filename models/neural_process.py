"""NP: the (latent) Neural Process of Garnelo et al. 2018, on the current frame's features.

Latent path only, mean aggregation, with the paper's sizes: MLP 32-64-128 (r of dimension 128)
and a latent MLP of the same structure.
"""

from __future__ import annotations

from dataclasses import dataclass

from ._np_core import NeuralProcessFamily, NPFamilyConfig

__all__ = ["NPConfig", "NP"]


@dataclass
class NPConfig(NPFamilyConfig):
    recurrent: bool = False
    latent: bool = True
    deterministic: str | None = None
    hidden: tuple = (32, 64, 128)
    latent_dim: int = 128
    decoder_hidden: tuple = (128, 128)


class NP(NeuralProcessFamily):
    name = "np"
    config_cls = NPConfig
