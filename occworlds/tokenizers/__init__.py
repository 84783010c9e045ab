"""Scene tokenizers: occupancy voxels <-> discrete tokens, one grid per scale (coarse first)."""

from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, Tokenizer, TokenizerConfig, TokenizerOutput, TokenScale
from .quantizer import QuantizerConfig, QuantizerOutput, VectorQuantizer
from .vqvae import VQVAE
from .vqvae2 import VQVAE2

__all__ = [
    "VQVAE",
    "VQVAE2",
    "QuantizedScale",
    "QuantizerConfig",
    "QuantizerOutput",
    "TokenScale",
    "Tokenizer",
    "TokenizerConfig",
    "TokenizerOutput",
    "VectorQuantizer",
    "VoxelAutoencoder",
    "VoxelAutoencoderConfig",
]
