"""Scene tokenizers: occupancy voxels <-> discrete tokens, one grid per scale (coarse first)."""

from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, Tokenizer, TokenizerConfig, TokenizerOutput, TokenScale
from .motion import DynamicStaticVQVAE, DynamicStaticVQVAEConfig
from .residual import ResidualVQVAE, ResidualVQVAEConfig
from .vqvae import VQVAE
from .vqvae2 import VQVAE2

__all__ = [
    "VQVAE",
    "VQVAE2",
    "DynamicStaticVQVAE",
    "DynamicStaticVQVAEConfig",
    "QuantizedScale",
    "ResidualVQVAE",
    "ResidualVQVAEConfig",
    "TokenScale",
    "Tokenizer",
    "TokenizerConfig",
    "TokenizerOutput",
    "VoxelAutoencoder",
    "VoxelAutoencoderConfig",
]
