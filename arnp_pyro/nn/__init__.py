"""Neural building blocks in plain torch (no Pyro calls): composed into the models."""

from .attention import Attention
from .decoders import GaussianDecoder, MixtureGaussianDecoder
from .encoders import DeterministicEncoder, LatentEncoder, WindowEncoder, masked_mean
from .mlp import MLP

__all__ = [
    "MLP",
    "Attention",
    "WindowEncoder",
    "LatentEncoder",
    "DeterministicEncoder",
    "GaussianDecoder",
    "MixtureGaussianDecoder",
    "masked_mean",
]
