"""Temporal mixers: shapes, gradients, and strict causality (the TimeMixer pyramid's alignment above all)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

import occworlds
from occworlds.layers import SMALL_SCORES, attention, causal_mask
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


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])  # the two attention paths
@pytest.mark.parametrize(("name", "fields"), SPECS)
@pytest.mark.parametrize("t", [0, 2, 3, 4, 7, 9])
def test_perturbing_the_future_never_changes_the_past(name, fields, t, dtype):
    torch.manual_seed(0)
    m = mixer(name, **fields).to(dtype)
    q, c = torch.randn(2, 11, 16, dtype=dtype), torch.randn(2, 11, 24, dtype=dtype)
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
    torch.testing.assert_close(m(q, c), m.self_attn(q, q, causal_mask(6, 6)))


def test_mixers_registered_and_config_roundtrip():
    assert {"plain", "timemixer"} <= set(occworlds.list_components("mixer"))
    m = mixer("timemixer", gate_init=1.0)
    assert occworlds.build("mixer", m.config).config == m.config


def test_attention_in_fp32_is_the_fused_kernel():
    q, k, v = torch.randn(3, 4, 5, 8), torch.randn(3, 4, 7, 8), torch.randn(3, 4, 7, 8)
    mask = causal_mask(5, 7, offset=2)
    assert torch.equal(attention(q, k, v, mask), F.scaled_dot_product_attention(q, k, v, attn_mask=mask))


@pytest.mark.parametrize(("queries", "keys"), [(6, 6), (1, 9), (1, SMALL_SCORES), (65, 64)])
def test_attention_in_bf16_matches_fp32(queries, keys):
    # Small score matrices take explicit matmuls in bf16 on the CPU, larger ones the kernel; both must give
    # fp32's values and gradients to bf16 rounding, under the same causal mask.
    torch.manual_seed(0)
    inputs = [torch.randn(2, 4, n, 16, requires_grad=True) for n in (queries, keys, keys)]
    low = [x.detach().bfloat16().requires_grad_() for x in inputs]
    mask = causal_mask(queries, keys, offset=keys - queries)
    weights = torch.randn(2, 4, queries, 16)
    for xs in (inputs, low):
        (attention(*xs, mask).float() * weights).sum().backward()
    assert attention(*low, mask).dtype == torch.bfloat16
    torch.testing.assert_close(attention(*low, mask).float(), attention(*inputs, mask), atol=3e-2, rtol=3e-2)
    for x, y in zip(inputs, low):
        torch.testing.assert_close(y.grad.float(), x.grad, atol=6e-2, rtol=6e-2)
