"""occworlds-fsq: finite scalar quantization as an occworlds quantizer (``fsq:fsq``).

Found through the ``occworlds.plugins`` entry point; importing this package registers it.
"""

from .fsq import FSQ, finite_scalar_quantize

__all__ = ["FSQ", "finite_scalar_quantize"]
__version__ = "0.1.0"
