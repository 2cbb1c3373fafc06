"""ARNP: the Attentive Recurrent Neural Process (Zhu, Qin, Wang & Zhao 2020), eq. 1-5.

A recurrent encoder Φ turns each L-frame window of surrounding-vehicle states into h_t (eq. 1);
a latent path z ~ q(z | s_C) and an attentive deterministic path r*(H_C, Y_C, H_T) feed the
decoder p(y_T | h_T, r*, z) (eq. 2); the guide is q(z | s_T) (eq. 3-5).
"""

from __future__ import annotations

from dataclasses import dataclass

from ._np_core import NeuralProcessFamily, NPFamilyConfig

__all__ = ["ARNPConfig", "ARNP", "ARNPBLRConfig", "ARNPBLR"]


@dataclass
class ARNPConfig(NPFamilyConfig):
    recurrent: bool = True
    latent: bool = True
    deterministic: str | None = "multihead"


class ARNP(NeuralProcessFamily):
    name = "arnp"
    config_cls = ARNPConfig


@dataclass
class ARNPBLRConfig(ARNPConfig):
    mean_function: str = "linear"


class ARNPBLR(ARNP):
    """ARNP whose decoder gives the deviation from the linear floor's mean (BLR, fitted on the
    training tasks before the first step) instead of from the constant-velocity extrapolation:
    where the floor already leads (the real sites' lane changes), the networks learn only what
    it misses."""

    name = "arnp-blr"
    config_cls = ARNPBLRConfig
    variant_of = "arnp"
