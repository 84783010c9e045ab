"""occworlds-fsq: discovered by entry point, conforms to the quantizer contract, plugs into both tokenizers
per level and composes into a world model."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from occworlds_fsq import FSQ, finite_scalar_quantize

import occworlds
from occworlds.testing import check_model, check_quantizer, check_tokenizer

FSQ_SPEC = {"type": "fsq:fsq", "levels": [4, 4, 4]}  # 64 codes
SMALL = {"base_channels": 16, "z_channels": 16, "code_dim": 16, "codebook_size": 64}


def test_discovered_through_the_entry_point_alone():
    code = "import occworlds; e = occworlds.registry.component_entry('quantizer', 'fsq:fsq'); print(e.plugin, e.module)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["fsq", "occworlds_fsq.fsq"]  # registered while loading the entry point, not by an import here
    listing = subprocess.run([sys.executable, "-m", "occworlds", "list", "fsq*"], capture_output=True, text=True)
    assert "fsq:fsq" in listing.stdout


def test_conforms_to_the_quantizer_contract():
    check_quantizer({"type": "fsq:fsq", "levels": [4, 4]}, shapes=((16, 8), (16, 2)))
    check_quantizer({"type": "fsq:fsq", "levels": [8, 4, 2]}, shapes=((64, 4),))


def test_each_dimension_takes_exactly_its_levels_and_the_codebook_matches():
    levels = torch.tensor([8, 5, 3])
    codes, digits = finite_scalar_quantize(torch.randn(20000, 3) * 4, levels)
    for i, L in enumerate(levels.tolist()):
        assert sorted(digits[:, i].unique().tolist()) == list(range(L))
        assert codes[:, i].unique().numel() == L
    fsq = FSQ(codebook_size=120, dim=3, levels=(8, 5, 3))
    assert fsq.grid.unique(dim=0).shape[0] == 120
    torch.testing.assert_close(fsq.grid[(digits * fsq.radix).sum(-1)], codes)  # code j's grid point is j's digits


def test_levels_must_make_the_codebook_size():
    with pytest.raises(occworlds.ConfigError, match="make 1000 codes, but the scale has codebook_size 512"):
        FSQ(codebook_size=512, dim=8, levels=(8, 5, 5, 5))


@pytest.mark.parametrize("tokenizer", ["vqvae", "vqvae2"])
def test_plugs_into_both_tokenizers(tokenizer):
    extra = {"level_channels": 16, "num_levels": 2, "quantizer": [FSQ_SPEC, "ema-vq"]} if tokenizer == "vqvae2" else {}
    check_tokenizer({"type": tokenizer, **SMALL, "quantizer": FSQ_SPEC, **extra}, grids=((16, 16, 4),))


def test_composes_into_a_world_model_that_trains_and_forecasts():
    check_model("occworld-tiny", tokenizer={**SMALL, "quantizer": FSQ_SPEC})
