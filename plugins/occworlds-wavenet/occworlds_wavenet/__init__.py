"""occworlds-wavenet: a gated causal convolution temporal mixer for occworlds (``wavenet:gated-conv``).

Found through the ``occworlds.plugins`` entry point; importing this package registers it.
"""

from .mixer import GatedCausalConv, GatedConvMixer

__all__ = ["GatedCausalConv", "GatedConvMixer"]
__version__ = "0.1.0"
