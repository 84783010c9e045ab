"""Scene tokenizers: occupancy voxels <-> discrete tokens, one grid per scale (coarse first)."""

from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, Tokenizer, TokenizerConfig, TokenizerOutput, TokenScale
from .residual import ResidualVQVAE, ResidualVQVAEConfig
from .vqvae import VQVAE
from .vqvae2 import VQVAE2

__all__ = [
    "VQVAE",
    "VQVAE2",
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
