"""Quantizers: OccWorld's VQ exactly, the EMA codebook and its hygiene, lookup-free quantization, and the
quantizer as a kind that every tokenizer builds per scale."""

from __future__ import annotations

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn.functional as F

import occworlds
from occworlds.config import ConfigError
from occworlds.quantizers import EMAVectorQuantizer, LookupFreeQuantizer, VectorQuantizer, squared_distances
from occworlds.tokenizers.losses import lovasz_softmax


def clusters(n_per: int = 64, centers: int = 4, dim: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, D, 1) vectors around a few well separated centres, and the centres."""
    g = torch.Generator().manual_seed(seed)
    means = torch.eye(centers, dim) * 10
    points = means.repeat_interleave(n_per, 0) + 0.1 * torch.randn(centers * n_per, dim, generator=g)
    return points[:, :, None], means


def test_default_is_occworld_with_exact_state_dict():
    vq = VectorQuantizer(codebook_size=512, dim=128)
    assert list(vq.state_dict()) == ["embedding.weight"]
    assert vq.codebook.abs().max() <= 1 / 512


def test_nearest_code_loss_and_straight_through():
    vq = VectorQuantizer(codebook_size=4, dim=2)
    with torch.no_grad():
        vq.embedding.weight.copy_(torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    z = torch.tensor([[0.9, 0.1], [0.2, 0.8]]).t()[None, :, :, None].requires_grad_()  # (1, 2, 2, 1)
    out = vq(z)
    assert out.indices.tolist() == [[[1], [2]]]
    z_q = torch.tensor([[1.0, 0.0], [0.0, 1.0]]).t()[None, :, :, None]
    mse = F.mse_loss(z_q, z.detach())
    torch.testing.assert_close(out.loss, 2 * mse)  # legacy with beta = 1: both terms weigh 1
    torch.testing.assert_close(out.quantized, z_q)
    out.quantized.sum().backward()
    torch.testing.assert_close(z.grad, torch.ones_like(z))  # straight-through: identity gradient


def test_legacy_flag_moves_beta():
    z = torch.randn(2, 2, 3, 1)
    vq = VectorQuantizer(codebook_size=8, dim=2, beta=0.25, legacy=False)
    legacy = VectorQuantizer(codebook_size=8, dim=2, beta=0.25)
    legacy.load_state_dict(vq.state_dict())
    # the two terms have equal values in the forward pass; only their gradients differ
    torch.testing.assert_close(vq(z).loss, legacy(z).loss)
    vq(z.requires_grad_()).loss.backward()
    commit_grad = z.grad.clone()
    z.grad = None
    legacy(z).loss.backward()
    torch.testing.assert_close(commit_grad * 4, z.grad)  # non-legacy: beta on the commitment term


def test_quantizes_in_fp32_under_autocast():
    torch.manual_seed(0)
    vq = VectorQuantizer(codebook_size=16, dim=8)
    z = torch.randn(2, 8, 4, 4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = vq(z.bfloat16())
    assert out.quantized.dtype == torch.bfloat16
    assert out.loss.dtype == torch.float32
    assert torch.equal(out.indices, vq(z.bfloat16().float()).indices)


def test_ema_moves_codes_to_cluster_means():
    torch.manual_seed(0)
    points, means = clusters()
    vq = EMAVectorQuantizer(codebook_size=4, dim=3, decay=0.5, kmeans_init=False, dead_code_threshold=0.0).train()
    with torch.no_grad():  # one code near each cluster, a unit away from its mean
        vq.embedding.weight.copy_(means + 1.0)
        vq.embed_avg.copy_(vq.embedding.weight)
    assert not vq.embedding.weight.requires_grad
    for _ in range(10):
        vq(points)
    dist_to_means = torch.cdist(vq.codebook, means).min(0).values
    assert dist_to_means.max() < 0.05


def test_kmeans_init_finds_the_clusters_once():
    torch.manual_seed(0)
    points, means = clusters()
    vq = VectorQuantizer(codebook_size=4, dim=3, kmeans_init=True).train()
    assert not bool(vq.initialized)
    vq(points)
    assert bool(vq.initialized)
    assert torch.cdist(vq.codebook, means).min(0).values.max() < 0.05
    assert "initialized" in vq.state_dict()


def test_dead_code_restart_revives_unused_codes():
    torch.manual_seed(0)
    points, _ = clusters(centers=4)
    vq = VectorQuantizer(codebook_size=16, dim=3, dead_code_threshold=1.0).train()
    with torch.no_grad():  # all codes far away from the data in one corner: only one can ever win
        vq.embedding.weight.copy_(torch.full((16, 3), -50.0) + 0.01 * torch.randn(16, 3))
    before = vq(points).stats["usage"]
    assert before * 16 == 1  # a single live code
    after = vq(points).stats["usage"]  # dead codes were restarted from the batch after the first step
    assert after * 16 >= 4
    assert "usage" in vq.state_dict()


def _ddp_worker(rank: int, world: int, path: str, points: torch.Tensor, out: dict) -> None:
    dist.init_process_group("gloo", init_method=f"file://{path}", rank=rank, world_size=world)
    torch.manual_seed(0)
    vq = EMAVectorQuantizer(codebook_size=4, dim=3, decay=0.5, kmeans_init=False, dead_code_threshold=0.0).train()
    vq(points.chunk(world)[rank])
    out[rank] = vq.codebook.clone()
    dist.destroy_process_group()


def test_ema_statistics_are_summed_across_processes(tmp_path):
    points, _ = clusters()
    points = points[torch.randperm(points.shape[0], generator=torch.Generator().manual_seed(1))]
    torch.manual_seed(0)
    single = EMAVectorQuantizer(codebook_size=4, dim=3, decay=0.5, kmeans_init=False, dead_code_threshold=0.0).train()
    single(points)
    manager = mp.Manager()
    out = manager.dict()
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "rendezvous"), points, out), nprocs=2, join=True)
    torch.testing.assert_close(out[0], out[1])
    torch.testing.assert_close(out[0], single.codebook, atol=1e-5, rtol=1e-5)


def _kmeans_worker(rank: int, world: int, path: str, points: torch.Tensor, out: dict) -> None:
    dist.init_process_group("gloo", init_method=f"file://{path}", rank=rank, world_size=world)
    torch.manual_seed(rank)  # different draws on each process: the result must still agree
    vq = VectorQuantizer(codebook_size=4, dim=3, kmeans_init=True).train()
    vq(points.chunk(world)[rank])
    out[rank] = vq.codebook.detach().clone()
    dist.destroy_process_group()


def test_kmeans_samples_every_process(tmp_path):
    """Each process holds two of the four clusters; k-means seeded from all of them finds all four."""
    points, means = clusters()
    manager = mp.Manager()
    out = manager.dict()
    mp.spawn(_kmeans_worker, args=(2, str(tmp_path / "rendezvous"), points, out), nprocs=2, join=True)
    torch.testing.assert_close(out[0], out[1])
    assert torch.cdist(out[0], means).min(0).values.max() < 0.05


def test_distances_match_the_direct_formula():
    a, b = torch.randn(50, 8), torch.randn(12, 8)
    torch.testing.assert_close(squared_distances(a, b), torch.cdist(a, b).pow(2), atol=1e-4, rtol=1e-4)


# ---- lookup-free quantization ---------------------------------------------------------------------
def test_lfq_ids_spell_the_signs_and_embed_gives_the_codes():
    torch.manual_seed(0)
    lfq = LookupFreeQuantizer(codebook_size=8, dim=3)  # b = D = 3: no projection
    z = torch.tensor([[0.5, -0.2, 0.1], [-1.0, -1.0, -1.0]])[:, :, None, None]  # (2, 3, 1, 1)
    out = lfq(z)
    assert out.indices.flatten().tolist() == [0b101, 0]
    torch.testing.assert_close(lfq.embed(out.indices.flatten()), torch.tensor([[1.0, -1.0, 1.0], [-1.0] * 3]))
    assert lfq.codebook.shape == (8, 3)


def test_lfq_entropy_term_spreads_the_codes():
    """Vectors bunched near one corner, moved by the loss alone: the entropy term spreads them over more
    codes; commitment alone keeps them where they are."""

    def perplexity_after_training(entropy_weight: float) -> float:
        torch.manual_seed(0)
        lfq = LookupFreeQuantizer(codebook_size=16, dim=4, entropy_weight=entropy_weight, entropy_temperature=1.0)
        z = (torch.randn(256, 4) * 0.3 + 0.5).requires_grad_()  # perplexity 2.0 of 16
        optimizer = torch.optim.SGD([z], lr=0.5)
        for _ in range(100):
            optimizer.zero_grad()
            lfq(z[:, :, None]).loss.backward()
            optimizer.step()
        return float(lfq(z[:, :, None]).stats["perplexity"])

    assert perplexity_after_training(0.0) < 2.1
    assert perplexity_after_training(1.0) > 4.0


def test_lfq_needs_a_power_of_two():
    with pytest.raises(ConfigError, match="not a power of two: use 512"):
        LookupFreeQuantizer(codebook_size=500, dim=8)


# ---- the kind (test_conformance.py runs the kit on the built-in ones) ---------------------------------
def test_format2_options_become_a_typed_spec():
    """Checkpoints of occworlds 0.1 held one class's options; they load as the quantizer they described."""
    old = {"beta": 1.0, "legacy": True, "ema": True, "decay": 0.9, "eps": 1e-5, "kmeans_init": True}
    tokenizer = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [16, 16, 4], "quantizer": old})
    assert isinstance(tokenizer.quantizer, EMAVectorQuantizer)
    spec = tokenizer.config["quantizer"]
    assert (spec["type"], spec["decay"], spec["kmeans_init"], spec["dead_code_threshold"]) == ("ema-vq", 0.9, True, 0.0)
    plain = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [16, 16, 4], "quantizer": {"beta": 0.5}})
    assert type(plain.quantizer) is VectorQuantizer and plain.config["quantizer"]["beta"] == 0.5


def test_vqvae2_takes_a_quantizer_per_level():
    spec = {
        "type": "vqvae2",
        "grid_size": [16, 16, 4],
        "base_channels": 16,
        "z_channels": 8,
        "level_channels": 16,
        "num_levels": 3,
        "codebook_size": [16, 32, 64],
        "quantizer": ["lfq", "ema-vq", "vq"],  # coarse first
    }
    tokenizer = occworlds.build("tokenizer", spec)
    kinds = [type(q) for q in reversed(tokenizer.quantizers)]  # the module list goes finest first
    assert kinds == [LookupFreeQuantizer, EMAVectorQuantizer, VectorQuantizer]
    assert [q.codebook_size for q in reversed(tokenizer.quantizers)] == [16, 32, 64]
    with pytest.raises(ConfigError, match="one for all scales or one per scale"):
        occworlds.build("tokenizer", {**spec, "quantizer": ["vq", "vq"]})


def _reference_lovasz(probs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """The per-class loop of Berman et al.'s reference implementation (classes='present')."""
    losses = []
    for c in range(probs.shape[1]):
        fg = (labels == c).float()
        if fg.sum() == 0:
            continue
        errors = (fg - probs[:, c]).abs()
        errors_sorted, perm = torch.sort(errors, 0, descending=True)
        fg_sorted = fg[perm]
        gts = fg_sorted.sum()
        intersection = gts - fg_sorted.cumsum(0)
        union = gts + (1 - fg_sorted).cumsum(0)
        jaccard = 1.0 - intersection / union
        jaccard[1:] = jaccard[1:] - jaccard[:-1]
        losses.append(torch.dot(errors_sorted, jaccard))
    return torch.stack(losses).mean()


def test_bucketed_lovasz_is_the_reference_loop_within_a_bucket():
    torch.manual_seed(0)
    probs = torch.randn(5000, 6).softmax(-1).requires_grad_()
    labels = torch.randint(0, 4, (5000,))  # classes 4 and 5 absent
    ours, reference = lovasz_softmax(probs, labels, bins=4096), _reference_lovasz(probs, labels)
    assert abs((ours - reference).item()) < 1 / 4096  # the bound the docstring gives
    (g_ours,), (g_reference,) = (torch.autograd.grad(v, probs) for v in (ours, reference))
    assert F.cosine_similarity(g_ours.flatten(), g_reference.flatten(), dim=0) > 0.99  # ties averaged
    coarse = lovasz_softmax(probs, labels, bins=8)  # wide buckets: visibly off, still within its bound
    assert 1e-4 < abs((coarse - reference).item()) < 1 / 8
    perfect = F.one_hot(labels, 6).float()
    assert lovasz_softmax(perfect, labels) == 0
