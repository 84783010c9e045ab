"""Scene tokenizers: OccWorld parity, the multi-scale VQ-VAE-2, the residual tokenizer, the protocol and bad input."""

from __future__ import annotations

import pytest
import torch
from conftest import checkpointing_check, shared_path, toy_scene
from occworld_reference import reference_attn_block, reference_decoder, reference_encoder, reference_resnet_block
from safetensors.torch import load_file, load_model, save_model

import occworlds
from occworlds.convert import convert_occworld_vae, strip_prefix
from occworlds.metrics import OccupancyIoU
from occworlds.tokenizers import VQVAE, VQVAE2, Tokenizer

TINY = {
    "vqvae": dict(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, codebook_size=32),
    "vqvae2": dict(
        grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, codebook_size=32, level_channels=32
    ),
    "residual-vqvae": dict(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, codebook_size=32),
    "dynamic-static-vqvae": dict(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, codebook_size=32),
}
ALL = list(TINY)


def tiny(name: str, **fields) -> Tokenizer:
    return occworlds.build("tokenizer", {"type": name, **TINY[name], **fields})


def test_vqvae_has_occworlds_parameter_count():
    assert sum(p.numel() for p in VQVAE().parameters()) == 14_168_272


@pytest.mark.usefixtures("parity_threads")
@pytest.mark.parametrize("exact", [False, True], ids=["fast", "exact-arithmetic"])
def test_vqvae_matches_official_occworld_outputs(exact):
    fixture = load_file(shared_path("fixtures", "occworld_vae_parity.safetensors"))
    model = VQVAE().eval()
    model.load_state_dict(convert_occworld_vae(strip_prefix(fixture, "weights.")), strict=True)
    occ = fixture["input.semantics"]
    with torch.no_grad(), occworlds.exact_arithmetic(exact):
        tokens = model.encode(occ)
        out = model(occ)
        from_tokens = model.decode(tokens)
    decisive_tokens = fixture["output.token_gap"] > 1e-5
    assert decisive_tokens.float().mean() > 0.99
    assert torch.equal(tokens[0][0][decisive_tokens], fixture["output.token_ids"][decisive_tokens])
    decisive_voxels = fixture["output.class_gap"].float() > 1e-4
    pred = out.logits.argmax(-1)
    assert torch.equal(pred[decisive_voxels], fixture["output.pred_classes"][decisive_voxels].long())
    crop = (slice(None), slice(None), slice(90, 110), slice(90, 110))
    torch.testing.assert_close(out.logits[crop], fixture["output.logits_crop"], atol=1e-4, rtol=0)
    torch.testing.assert_close(from_tokens[crop], fixture["output.logits_from_tokens_crop"], atol=1e-4, rtol=0)
    torch.testing.assert_close(out.losses["vq"], fixture["output.embed_loss"][0], rtol=1e-5, atol=0)


def test_exact_arithmetic_blocks_equal_the_official_formulas_bit_for_bit():
    torch.manual_seed(0)
    model = VQVAE(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, codebook_size=32).eval()
    encoder, decoder = model.encoder, model.decoder
    resnet, attention = encoder.down[0].block[0], encoder.mid.attn_1
    x, z = torch.randn(2, 32, 16, 16), torch.randn(2, 16, 8, 8)
    folded = torch.randn(2, encoder.conv_in.in_channels, 32, 32)
    attended = torch.randn(2, attention.q.in_channels, 8, 8)
    sizes = [(32, 32), (16, 16), (8, 8)]
    blocks = {
        "ResnetBlock": (lambda: resnet(x), lambda: reference_resnet_block(resnet, x)),
        "AttnBlock": (lambda: attention(attended), lambda: reference_attn_block(attention, attended)),
        "Encoder2D": (lambda: encoder(folded), lambda: reference_encoder(encoder, folded)),
        "Decoder2D": (lambda: decoder(z, sizes), lambda: reference_decoder(decoder, z, sizes)),
    }
    with torch.no_grad():
        for name, (ours, official) in blocks.items():
            with occworlds.exact_arithmetic():
                assert torch.equal(ours(), official()), name


def test_vqvae2_full_size_grids_and_shapes():
    model = VQVAE2().eval()
    assert [s.grid for s in model.scales] == [(13, 13), (25, 25), (50, 50)]
    occ = torch.randint(0, 18, (2, 3, 200, 200, 16), dtype=torch.uint8)
    with torch.no_grad():
        tokens = model.encode(occ)
        logits = model.decode(tokens)
    assert [tuple(t.shape) for t in tokens] == [(2, 3, 13, 13), (2, 3, 25, 25), (2, 3, 50, 50)]
    assert all(t.dtype == torch.int64 for t in tokens)
    assert logits.shape == (2, 3, 200, 200, 16, 18)


@pytest.mark.parametrize("name", ALL)
def test_protocol_shapes_and_outputs(name):
    torch.manual_seed(0)
    model = tiny(name)
    occ = toy_scene((32, 32, 4), frames=3)[None].repeat(2, 1, 1, 1, 1)
    out = model(occ)
    assert out.logits.shape == (2, 3, 32, 32, 4, 18)
    assert [tuple(t.shape[2:]) for t in out.tokens] == [s.grid for s in model.scales]
    assert set(out.losses) == {"recon", "lovasz", "vq"}
    assert torch.isfinite(out.loss)
    assert all(k.split("/")[0] in {"perplexity", "usage"} for k in out.stats)
    codes = model.embed(out.tokens)
    assert [tuple(c.shape) for c in codes] == [(2, 3, s.code_dim, *s.grid) for s in model.scales]
    assert model.decode(out.tokens).shape == out.logits.shape
    model.eval()
    assert all(torch.equal(a, b) for a, b in zip(model.encode(occ), model.encode(occ)))


@pytest.mark.parametrize("name", ALL)
def test_a_decoded_frame_does_not_depend_on_the_frames_beside_it(name):
    torch.manual_seed(0)
    model = tiny(name).eval()
    tokens = [torch.randint(0, 32, (2, 3, *s.grid)) for s in model.scales]  # 16 x 16 and smaller grids
    with torch.no_grad():
        together = model.decode(tokens)
        for b in range(2):
            for t in range(3):
                alone = model.decode([ids[b : b + 1, t : t + 1] for ids in tokens])
                assert torch.equal(together[b, t], alone[0, 0]), (b, t)


@pytest.mark.parametrize("name", ALL)
def test_gradients_reach_every_parameter(name):
    torch.manual_seed(0)
    model = tiny(name)
    model(toy_scene((32, 32, 4), frames=2)[None]).loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f"no gradient reached {missing}"
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


@pytest.mark.parametrize("name", ALL)
def test_activation_checkpointing_keeps_the_gradients_and_fewer_activations(name):
    torch.manual_seed(0)
    model, occ = tiny(name), toy_scene((32, 32, 4), frames=2)[None]
    checkpointing_check(model, lambda: model(occ).loss)


@pytest.mark.parametrize("name", ALL)
def test_seeded_init_is_deterministic_and_save_load_roundtrips(name, tmp_path):
    torch.manual_seed(3)
    a = tiny(name).eval()
    torch.manual_seed(3)
    b = tiny(name).eval()
    occ = toy_scene((32, 32, 4), frames=2)[None]
    with torch.no_grad():
        assert torch.equal(a.decode(a.encode(occ)), b.decode(b.encode(occ)))
    save_model(a, str(tmp_path / "tok.safetensors"))
    c = occworlds.build("tokenizer", a.config).eval()
    missing, unexpected = load_model(c, str(tmp_path / "tok.safetensors"), strict=True)
    assert not missing and not unexpected
    with torch.no_grad():
        assert torch.equal(a.decode(a.encode(occ)), c.decode(c.encode(occ)))


def test_tokenizers_registered():
    assert {"vqvae", "vqvae2", "residual-vqvae", "dynamic-static-vqvae"} <= set(occworlds.list_components("tokenizer"))


def test_vqvae2_levels_and_per_level_codebooks():
    model = tiny("vqvae2", num_levels=2, codebook_size=[8, 16], code_dim=[4, 8])
    assert [(s.grid, s.codebook_size, s.code_dim) for s in model.scales] == [((4, 4), 8, 4), ((8, 8), 16, 8)]
    assert [tuple(b.shape) for b in model.codebooks()] == [(8, 4), (16, 8)]
    with pytest.raises(occworlds.ConfigError, match="one per level"):
        tiny("vqvae2", num_levels=3, codebook_size=[8, 16])


def test_residual_tokenizer_shares_one_codebook_over_its_scales():
    model = tiny("residual-vqvae")
    assert [s.grid for s in model.scales] == [(2, 2), (4, 4), (8, 8)]
    books = model.codebooks()
    assert len(books) == 3 and all(book is books[0] for book in books)
    assert sum("quantizers" in key and "embedding" in key for key in model.state_dict()) == 1  # one codebook
    own = tiny("residual-vqvae", shared_codebook=False, quantizer=["lfq", "ema-vq", "vq"])
    assert len({id(book) for book in own.codebooks()}) == 3
    explicit = tiny("residual-vqvae", grids=[[1, 1], [2, 2], [3, 3], [5, 5], [8, 8]])
    assert [s.grid for s in explicit.scales] == [(1, 1), (2, 2), (3, 3), (5, 5), (8, 8)]


def test_each_residual_scale_quantizes_what_the_coarser_scales_left():
    """VAR's scheme: r_k = area(f - sum_{j<k} phi_j(bicubic(e_j))), and the decoder sees that sum over all scales."""
    torch.manual_seed(0)
    model = tiny("residual-vqvae").eval()
    occ = toy_scene((32, 32, 4), frames=2)[None]
    with torch.no_grad():
        quantized = model.quantize(occ)
        f = model.quant_conv(model.encode_voxels(occ))  # (2, 16, 8, 8)
        explained = torch.zeros_like(f)
        for k, q in enumerate(quantized):
            expected = torch.nn.functional.interpolate(f - explained, size=model.scales[k].grid, mode="area")
            torch.testing.assert_close(q.features[0], expected, rtol=0, atol=1e-6)
            codes = model.quantizer_of(k).embed(q.indices[0]).permute(0, 3, 1, 2)
            up = torch.nn.functional.interpolate(codes, size=(8, 8), mode="bicubic", align_corners=False)
            explained = explained + model.phis[k](up)
        logits = model.decode_voxels(model.post_quant_conv(explained), batch=1)
        # decode() runs frame by frame, this test two at once: kernels differ by up to 1e-4 (Tokenizer._decode)
        torch.testing.assert_close(model.decode([q.indices for q in quantized]), logits, rtol=0, atol=2e-4)


def test_a_one_scale_residual_tokenizer_is_the_vqvae():
    """One scale on the finest grid and no refinement: the same tokens and logits as the VQ-VAE's weights give."""
    torch.manual_seed(0)
    vqvae = tiny("vqvae").eval()
    residual = tiny("residual-vqvae", grids=[[8, 8]], phi_ratio=0.0).eval()
    state = {k.replace("quantizer.", "quantizers.0."): v for k, v in vqvae.state_dict().items()}
    residual.load_state_dict(state, strict=True)
    occ = toy_scene((32, 32, 4), frames=2)[None]
    with torch.no_grad():
        tokens = vqvae.encode(occ)
        assert torch.equal(residual.encode(occ)[0], tokens[0])
        torch.testing.assert_close(residual.decode(tokens), vqvae.decode(tokens), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (dict(quantizer=["vq", "vq", "vq"]), "shared codebook takes one quantizer spec"),
        (dict(grids=[[4, 4], [32, 32]]), "within the finest token grid"),
        (dict(grids=[[8, 8], [4, 4]]), "coarse first"),
        (dict(phi_ratio=1.5), r"phi_ratio must lie in \[0, 1\]"),
    ],
)
def test_residual_tokenizer_config_errors(fields, message):
    with pytest.raises(occworlds.ConfigError, match=message):
        tiny("residual-vqvae", **fields)


def test_dynamic_and_static_voxels_are_encoded_apart():
    torch.manual_seed(0)
    model = tiny("dynamic-static-vqvae", dynamic_codebook_size=16).eval()
    assert [(s.grid, s.codebook_size) for s in model.scales] == [((8, 8), 32), ((8, 8), 16)]
    occ = toy_scene((32, 32, 4), frames=2)[None]
    occ[0, :, 10:14, 10:14, :2] = 4  # a car
    static, dynamic = model.split(occ)
    moving = model.is_dynamic[occ.long()]
    assert moving.any() and torch.equal(static[moving], torch.full_like(static[moving], 17))
    assert torch.equal(dynamic[moving], occ[moving]) and bool((dynamic[~moving] == 17).all())
    with torch.no_grad():
        tokens = model.encode(occ)
        logits = model.decode(tokens)
        assert torch.equal(tokens[0], model.static.encode(static)[0])  # each branch sees its own voxels
        assert torch.equal(tokens[1], model.dynamic.encode(dynamic)[0])
        torch.testing.assert_close(logits.exp().sum(-1), torch.ones(logits.shape[:-1]))  # one distribution
        # A dynamic class's probability is the dynamic branch's alone: other static tokens leave it as it is.
        other = model.decode([torch.randint(0, 32, tokens[0].shape), tokens[1]])
        dynamic_ids = list(model.cfg.dynamic_classes)
        torch.testing.assert_close(other[..., dynamic_ids], logits[..., dynamic_ids], rtol=0, atol=1e-5)
        assert not torch.allclose(other[..., 0], logits[..., 0])  # a static class's is not
    with pytest.raises(occworlds.ConfigError, match="free .17. excluded"):
        tiny("dynamic-static-vqvae", dynamic_classes=[4, 17])


def test_odd_grid_sizes_round_up():
    model = occworlds.build(
        "tokenizer", {**TINY["vqvae2"], "type": "vqvae2", "grid_size": (20, 12, 4), "num_levels": 3}
    ).eval()
    assert [s.grid for s in model.scales] == [(2, 1), (3, 2), (5, 3)]
    occ = torch.randint(0, 18, (1, 1, 20, 12, 4))
    with torch.no_grad():
        assert model.decode(model.encode(occ)).shape == (1, 1, 20, 12, 4, 18)


@pytest.mark.parametrize(
    ("occ", "message"),
    [
        (torch.zeros(1, 1, 32, 32, 4), "integer class ids"),
        (torch.zeros(1, 32, 32, 4, dtype=torch.long), r"shape \(B, T, X, Y, Z\)"),
        (torch.full((1, 1, 32, 32, 4), 18), r"outside \[0, 17\]"),
        (torch.zeros(1, 1, 32, 8, 4, dtype=torch.long), r"grid \(32, 8, 4\), but this model expects \(32, 32, 4\)"),
    ],
)
def test_bad_input(occ, message):
    with pytest.raises(ValueError, match=message):
        tiny("vqvae").encode(occ)


def test_grid_not_divisible_by_stride():
    with pytest.raises(ValueError, match=r"divisible by the encoder stride 4"):
        VQVAE(grid_size=(18, 16, 4))
    with pytest.raises(ValueError, match=r"divisible by the encoder stride 8 \(patch_size \* 2"):
        VQVAE(grid_size=(36, 32, 4), patch_size=2)
    with pytest.raises(ValueError, match="patch_size must be >= 1"):
        VQVAE(grid_size=(32, 32, 4), patch_size=0)


@pytest.mark.parametrize("name", ["vqvae", "vqvae2", "residual-vqvae"])  # dynamic-static: two vqvae inside
def test_patches_fold_blocks_of_columns_into_channels(name):
    """patch_size 2 with one ResNet level: the same 2x2-column tokens as two levels, every conv on the token grid."""
    torch.manual_seed(0)
    patched = tiny(name, patch_size=2, channel_mult=(1,), attn_levels=())
    levels = tiny(name, channel_mult=(1, 2), attn_levels=())
    assert patched.scales == levels.scales and patched.scales[-1].grid == (16, 16)
    assert patched.encoder.conv_in.in_channels == 4 * 4 * 8  # 2 x 2 columns of Z = 4 voxels, 8 dims each
    occ = toy_scene((32, 32, 4), frames=2)[None]
    out = patched(occ)
    assert out.logits.shape == (1, 2, 32, 32, 4, 18)
    out.loss.backward()
    assert all(p.grad is not None for p in patched.parameters() if p.requires_grad)
    # Space to depth and back is a permutation: a voxel's logits depend on its own column's slot.
    folded = patched.class_embeds.fold(occ)
    assert torch.equal(torch.nn.functional.pixel_shuffle(torch.nn.functional.pixel_unshuffle(folded, 2), 2), folded)


def test_bad_tokens():
    model = tiny("vqvae2")
    tokens = model.encode(toy_scene((32, 32, 4))[None])
    with pytest.raises(ValueError, match="Expected 3 token grids"):
        model.decode(tokens[:2])
    with pytest.raises(ValueError, match=r"Tokens of scale 0 must be \(B, T, 2, 2\)"):
        model.decode([tokens[1], tokens[1], tokens[2]])


def test_soft_labels_are_distributions_peaked_at_the_nearest_code():
    torch.manual_seed(0)
    model = tiny("vqvae2").eval()
    quantized = model.quantize(toy_scene((32, 32, 4), frames=2)[None])
    soft = model.soft_labels([q.features for q in quantized], temperature=1e-4)
    for probs, q in zip(soft, quantized):
        torch.testing.assert_close(probs.sum(-1), torch.ones_like(probs[..., 0]))
        assert torch.equal(probs.argmax(-1), q.indices)


@pytest.mark.slow
def test_tiny_vqvae2_overfits_a_few_frames():
    torch.manual_seed(0)
    occ = toy_scene((32, 32, 4), frames=2)[None]
    model = VQVAE2(
        grid_size=(32, 32, 4),
        codebook_size=64,
        base_channels=16,
        z_channels=32,
        code_dim=32,
        level_channels=32,
        channel_mult=(1, 2),
        attn_levels=(1,),
        num_levels=2,
    )
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-3)
    # At 600 steps the loss still jumps between 0.45 and 0.9 and the three rare classes come and go
    # (mIoU 86 after 600 steps on an AMD EPYC, deterministically); by 800 all are learnt (mIoU 100).
    for _ in range(800):
        loss = model(occ).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        pred = model.decode(model.encode(occ)).argmax(-1)
    metric = OccupancyIoU(num_steps=2)
    metric.update(pred, occ)
    scores = metric.compute()
    present = [c for c in range(17) if (occ == c).any()]
    assert min(scores.miou) > 90
    assert sum(scores.per_class[0][c] for c in present) / len(present) > 85
