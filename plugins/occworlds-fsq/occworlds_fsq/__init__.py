"""occworlds-fsq: a finite-scalar-quantization tokenizer for occworlds (``fsq:fsq``).

Found through the ``occworlds.plugins`` entry point; importing this package registers it.
"""

from .fsq import FSQTokenizer, finite_scalar_quantize

__all__ = ["FSQTokenizer", "finite_scalar_quantize"]
__version__ = "0.1.0"
