"""Temporal mixers: shapes, gradients, and strict causality (the TimeMixer pyramid's alignment above all)."""

from __future__ import annotations

import pytest
import torch

import occworlds
from occworlds.mixers import CausalPyramid


def mixer(name: str, **fields):
    return occworlds.build("mixer", {"type": name, **fields}, dim=16, context_dim=24, num_heads=4)


SPECS = [("plain", {}), ("timemixer", {}), ("timemixer", {"coarse_padding": "valid"})]


@pytest.mark.parametrize(("name", "fields"), SPECS)
def test_shapes_gradients_determinism(name, fields):
    torch.manual_seed(0)
    m = mixer(name, **fields)
    q, c = torch.randn(3, 11, 16), torch.randn(3, 11, 24)
    out = m(q, c)
    assert out.shape == (3, 11, 16) and out.dtype == torch.float32
    out.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())
    torch.manual_seed(0)
    assert torch.equal(mixer(name, **fields)(q, c), out.detach())


@pytest.mark.parametrize(("name", "fields"), SPECS)
@pytest.mark.parametrize("t", [0, 2, 3, 4, 7, 9])
def test_perturbing_the_future_never_changes_the_past(name, fields, t):
    torch.manual_seed(0)
    m = mixer(name, **fields)
    q, c = torch.randn(2, 11, 16), torch.randn(2, 11, 24)
    q2, c2 = q.clone(), c.clone()
    q2[:, t + 1 :] += torch.randn_like(q2[:, t + 1 :])
    c2[:, t + 1 :] += torch.randn_like(c2[:, t + 1 :])
    a, b = m(q, c), m(q2, c2)
    torch.testing.assert_close(a[:, : t + 1], b[:, : t + 1], rtol=0, atol=0)
    if t < 10:
        assert not torch.allclose(a[:, t + 1 :], b[:, t + 1 :])


@pytest.mark.parametrize(("padding", "ends"), [("causal", [0, 4, 8]), ("valid", [3, 7])])
def test_pyramid_steps_end_where_they_say(padding, ends):
    torch.manual_seed(0)
    pyramid = CausalPyramid(4, padding)
    x = torch.randn(1, 11, 4)
    base = pyramid(x)
    assert base.shape[1] == len(ends)
    assert pyramid.block_ends(len(ends)).tolist() == ends
    for j, end in enumerate(ends):
        later = x.clone()
        later[:, end + 1 :] += 1.0  # after step j's block: step j must not change
        torch.testing.assert_close(pyramid(later)[:, : j + 1], base[:, : j + 1], rtol=0, atol=0)
        inside = x.clone()
        inside[:, end] += 1.0  # the block's last frame: step j changes
        assert not torch.allclose(pyramid(inside)[:, j], base[:, j])


def test_timemixer_gates_start_balanced_and_learn():
    m = mixer("timemixer")
    assert torch.sigmoid(m.gate_coarse) == 0.5 == torch.sigmoid(m.gate_fine)
    m(torch.randn(2, 8, 16), torch.randn(2, 8, 24)).sum().backward()
    assert m.gate_coarse.grad != 0 and m.gate_fine.grad != 0


def test_timemixer_with_closed_gates_is_self_attention():
    m = mixer("timemixer", gate_init=-1e4)
    q, c = torch.randn(2, 6, 16), torch.randn(2, 6, 24)
    from occworlds.layers import causal_mask

    torch.testing.assert_close(m(q, c), m.self_attn(q, q, causal_mask(6, 6)))


def test_mixers_registered_and_config_roundtrip():
    assert {"plain", "timemixer"} <= set(occworlds.list_components("mixer"))
    m = mixer("timemixer", gate_init=1.0)
    assert occworlds.build("mixer", m.config).config == m.config
