"""Temporal mixers: how each frame's query gathers information from the past, causally."""

from .base import MixerConfig, TemporalMixer
from .plain import PlainMixer
from .timemixer import CausalPyramid, TimeMixer

__all__ = ["CausalPyramid", "MixerConfig", "PlainMixer", "TemporalMixer", "TimeMixer"]
