"""ANP: the Attentive Neural Process (Kim et al. 2019) on the current frame's features.

The ARNP without its recurrent encoder: ARNP vs ANP isolates what the window encoder adds.
"""

from __future__ import annotations

from dataclasses import dataclass

from ._np_core import NeuralProcessFamily, NPFamilyConfig

__all__ = ["ANPConfig", "ANP"]


@dataclass
class ANPConfig(NPFamilyConfig):
    recurrent: bool = False
    latent: bool = True
    deterministic: str | None = "multihead"


class ANP(NeuralProcessFamily):
    name = "anp"
    config_cls = ANPConfig
