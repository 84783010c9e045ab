"""occworlds-wavenet: discovered by entry point, conforms to the mixer contract, composes into CascadeOcc."""

from __future__ import annotations

import subprocess
import sys

import torch

import occworlds
from occworlds.testing import check_mixer, check_model


def test_discovered_through_the_entry_point_alone():
    code = "import occworlds; e = occworlds.registry.component_entry('mixer', 'wavenet:gated-conv'); print(e.plugin)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["wavenet"]
    listing = subprocess.run([sys.executable, "-m", "occworlds", "list", "wavenet*"], capture_output=True, text=True)
    assert "wavenet:gated-conv" in listing.stdout


def test_conforms_to_the_mixer_contract():
    check_mixer("wavenet:gated-conv")
    check_mixer({"type": "wavenet:gated-conv", "num_layers": 1, "kernel_size": 3})


def test_sees_exactly_its_receptive_field():
    torch.manual_seed(0)
    mixer = occworlds.build("mixer", {"type": "wavenet:gated-conv", "dim": 8, "context_dim": 8, "num_heads": 1})
    query, context = torch.randn(2, 12, 8), torch.randn(2, 12, 8)
    changed = context.clone()
    changed[:, 3] += 1.0  # kernel 2, dilations 1, 2, 4: frame t sees frames t-7 .. t
    diff = (mixer(query, changed) - mixer(query, context)).abs().amax(dim=(0, 2))
    assert (diff[:3] == 0).all() and (diff[3:11] > 0).all() and diff[11] == 0


def test_composes_into_cascadeocc_that_trains_and_forecasts():
    check_model("cascadeocc-tiny", forecaster={"mixer": {"type": "wavenet:gated-conv"}})
