"""A procedural driving world written in the Occ3D layout: static city, traffic, ego, visibility."""

from .generate import SynthConfig, synthesize

__all__ = ["SynthConfig", "synthesize"]
