"""occworlds-fsq: discovered by entry point, conforms to the tokenizer contract, composes into a world model."""

from __future__ import annotations

import subprocess
import sys

import torch
from occworlds_fsq import finite_scalar_quantize

import occworlds
from occworlds.testing import check_model, check_tokenizer

SMALL = {"type": "fsq:fsq", "base_channels": 16, "z_channels": 16, "levels": [5, 4, 3]}


def test_discovered_through_the_entry_point_alone():
    code = "import occworlds; e = occworlds.registry.component_entry('tokenizer', 'fsq:fsq'); print(e.plugin, e.module)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["fsq", "occworlds_fsq.fsq"]  # registered while loading the entry point, not by an import here
    listing = subprocess.run([sys.executable, "-m", "occworlds.cli", "list", "fsq*"], capture_output=True, text=True)
    assert "fsq:fsq" in listing.stdout


def test_conforms_to_the_tokenizer_contract():
    check_tokenizer(SMALL)


def test_each_dimension_takes_exactly_its_levels_and_the_codebook_matches():
    levels = torch.tensor([8, 5, 3])
    codes, continuous, digits = finite_scalar_quantize(torch.randn(20000, 3) * 4, levels)
    for i, L in enumerate(levels.tolist()):
        assert sorted(digits[:, i].unique().tolist()) == list(range(L))
        assert codes[:, i].unique().numel() == L
    assert ((codes - continuous).abs() <= 0.5 / (levels // 2) + 1e-6).all()  # at most half a step each
    tokenizer = occworlds.build("tokenizer", {**SMALL, "grid_size": [16, 16, 4], "levels": [8, 5, 3]})
    assert tokenizer.scales[0].codebook_size == 120 and tokenizer.codebook.unique(dim=0).shape[0] == 120
    radix = torch.tensor([1, 8, 40])
    torch.testing.assert_close(tokenizer.codebook[(digits * radix).sum(-1)], codes)


def test_composes_into_a_world_model_that_trains_and_forecasts():
    # OccWorld's forecaster attends at the code width: 4 dimensions for its 4 heads.
    check_model("occworld-tiny", tokenizer={**SMALL, "levels": [5, 5, 4, 4]})
