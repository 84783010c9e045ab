import warnings

import pytest
import torch

from occworlds.precision import PRECISIONS, autocast


def test_precisions_by_name():
    assert PRECISIONS == ("fp32", "bf16", "fp16")
    x = torch.randn(4, 4)
    with autocast("cpu", "fp32"):
        assert (x @ x).dtype == torch.float32
    with autocast(torch.device("cpu"), "bf16"):
        assert (x @ x).dtype == torch.bfloat16


def test_bad_precisions_are_named():
    with pytest.raises(ValueError, match="fp16 needs CUDA; use bf16"):
        autocast("cpu", "fp16")
    with pytest.raises(ValueError, match="Unknown precision 'fp8'; choose one of fp32, bf16, fp16"):
        autocast("cpu", "fp8")


def test_bf16_where_it_is_emulated_warns_once_before_any_work(monkeypatch):
    from occworlds import precision

    monkeypatch.setattr(precision, "_warned", set())
    monkeypatch.setattr(precision, "native_bf16", lambda device: False)
    with pytest.warns(RuntimeWarning, match=r"bf16 on this cpu .* is emulated: .* Use precision fp32 here"):
        precision.check_precision("cpu", "bf16")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per device type: the training loop's autocast stays quiet
        with precision.autocast("cpu", "bf16"):
            pass
    assert precision.default_precisions("cpu") == ("fp32",)
    monkeypatch.setattr(precision, "native_bf16", lambda device: True)
    assert precision.default_precisions("cpu") == ("fp32", "bf16")


def test_the_cpu_kind_names_its_vector_instructions():
    from occworlds.precision import cpu_kind, native_bf16

    assert cpu_kind() in ("AMX", "AVX-512 BF16", "AVX-512", "AVX2", "DEFAULT", "NO AVX", "Z VECTOR", "VSX", "SVE256")
    assert native_bf16("cpu") == (cpu_kind() in ("AMX", "AVX-512 BF16"))
