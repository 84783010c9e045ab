"""The conformance kit: the contract every quantizer, tokenizer, mixer and forecaster meets, built-in or plugin.

Call it from any pytest suite::

    from occworlds.testing import check_forecaster, check_mixer, check_model, check_quantizer, check_tokenizer

    def test_my_mixer_conforms():
        check_mixer("mypkg:wavenet")                  # a registered name, or a spec dict

    def test_a_world_model_with_it_trains():
        check_model("cascadeocc-tiny", forecaster={"mixer": {"type": "mypkg:wavenet"}})

Each function builds the component through the registry at two sizes and runs every check; the first
failure raises :class:`ConformanceError` naming the check and why. The checks: the component is a
subclass of its kind's base class; output shapes and dtypes at two sizes and two sequence lengths;
gradients reach every trainable parameter; the same seed builds the same weights and the same input
gives the same output; causality (perturbing a later frame never changes an earlier output; for a
tokenizer, frames are encoded independently); incremental computation (a mixer's ``step``, a caching
forecaster's ``RolloutCache``) equals the full pass; ``save_pretrained`` and ``from_pretrained``
record the registry's kind and give the same outputs; the config rebuilds the same architecture;
bf16 autocast runs and stays finite.
"""

from .checks import ConformanceError
from .forecasters import check_forecaster
from .mixers import check_mixer
from .models import check_model
from .quantizers import check_quantizer
from .tokenizers import check_tokenizer

__all__ = ["ConformanceError", "check_forecaster", "check_mixer", "check_model", "check_quantizer", "check_tokenizer"]
