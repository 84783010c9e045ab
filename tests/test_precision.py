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
