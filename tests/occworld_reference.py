"""Test-only references of OccWorld's code, written as the official code computes.

- ``ReferenceTransformer`` / ``ReferenceWorldModel``: OccWorld's PlanUAutoRegTransformer in the official
  module layout, with ``nn.MultiheadAttention``, the official bool mask (True = masked) and ModuleList
  nesting, so that it loads state dicts with official names. The test compares it with the ``occworld``
  forecaster after ``occworlds.convert`` renames the same weights.
- ``reference_*``: the VQ-VAE's blocks (``model/VAE/vae_2d_resnet.py``, after taming-transformers) as
  plain functions of our modules' weights, formula for formula and in the official operation order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from occworlds.forecasters.blocks import UnetBlock


class FFN(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


def _mlp(a: int, b: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(a, b), nn.ReLU(), nn.Linear(b, b), nn.ReLU())


class ReferenceTransformer(nn.Module):
    def __init__(self, C, H, W, channels, layers, pose_layers, heads, frames, codebook):
        super().__init__()
        self.temporal_embeddings = nn.Embedding(frames + 1, C)
        self.pose_temporal_embeddings = nn.Embedding(frames + 1, C)

        def temporal(d):
            return nn.ModuleList(
                nn.ModuleList(
                    [nn.MultiheadAttention(d, heads, batch_first=True), nn.LayerNorm(d), FFN(d), nn.LayerNorm(d)]
                )
                for _ in range(layers)
            )

        def pose(d):
            return nn.ModuleList(
                nn.ModuleList(
                    [
                        nn.MultiheadAttention(d, heads, batch_first=True),
                        nn.LayerNorm(d),
                        nn.MultiheadAttention(d, heads, batch_first=True),
                        nn.LayerNorm(d),
                        FFN(d),
                        nn.LayerNorm(d),
                    ]
                )
                for _ in range(pose_layers)
            )

        Hs, Ws = [H], [W]
        for _ in channels[1:]:
            Hs.append(Hs[-1] // 2)
            Ws.append(Ws[-1] // 2)
        names = ["temporal_attentions_en", "encoders", "downsamples", "pose_en", "pose_attn_en"]
        for n in [*names, "upsamples", "temporal_attentions_de", "decoders", "pose_up", "pose_attn_de", "pose_de"]:
            setattr(self, n, nn.ModuleList())
        pre = C
        for ch, h, w in zip(channels[:-1], Hs[:-1], Ws[:-1]):
            self.temporal_attentions_en.append(temporal(pre))
            self.encoders.append(nn.Sequential(UnetBlock((h, w), pre, ch), UnetBlock((h, w), ch, ch)))
            self.downsamples.append(nn.Conv2d(ch, ch, 2, 2))
            self.pose_en.append(_mlp(pre, ch))
            self.pose_attn_en.append(pose(pre))
            pre = ch
        mid = channels[-1]
        self.mid = nn.Sequential(UnetBlock((pre, Hs[-1], Ws[-1]), pre, mid), UnetBlock((mid, Hs[-1], Ws[-1]), mid, mid))
        self.pose_mid = _mlp(pre, mid)
        pre = mid
        for ch, h, w in zip(channels[-2::-1], Hs[-2::-1], Ws[-2::-1]):
            agg = 2 * ch
            self.upsamples.append(nn.ConvTranspose2d(pre, ch, 2, 2))
            self.temporal_attentions_de.append(temporal(agg))
            self.decoders.append(nn.Sequential(UnetBlock((agg, h, w), agg, ch), UnetBlock((ch, h, w), ch, ch)))
            self.pose_up.append(nn.Linear(pre, ch))
            self.pose_attn_de.append(pose(agg))
            self.pose_de.append(_mlp(agg, ch))
            pre = ch
        self.conv_out = nn.Conv2d(pre, codebook, 3, 1, 1)
        self.pose_out = nn.Linear(pre, C)

    def forward(self, tokens, pose_tokens):
        B, F = tokens.shape[:2]
        mask = torch.ones(F, F, dtype=torch.bool).triu(1)  # official: True where j > i is masked
        tokens = rearrange(tokens, "b f c h w -> b f h w c")
        q = tokens + self.temporal_embeddings.weight[None, 1 : F + 1, None, None]
        t = tokens + self.temporal_embeddings.weight[None, :F, None, None]
        pq = pose_tokens + self.pose_temporal_embeddings.weight[None, 1 : F + 1]
        pt = pose_tokens + self.pose_temporal_embeddings.weight[None, :F]

        def pose_block(layers, pq, pt, q_bfchw_or_bfhwc, channels_last):
            for mha_t, n1, mha_s, n2, ffn, n3 in layers:
                pq = n1(pq + mha_t(pq, pt, pt, need_weights=False, attn_mask=mask)[0])
                p = rearrange(pq, "b f c -> (b f) 1 c")
                pat = "b f h w c -> (b f) (h w) c" if channels_last else "(b f) c h w -> (b f) (h w) c"
                s = rearrange(q_bfchw_or_bfhwc, pat, b=B, f=F)
                p = n2(p + mha_s(p, s, s, need_weights=False)[0])
                p = n3(p + ffn(p))
                pq = rearrange(p, "(b f) 1 c -> b f c", b=B)
            return pq

        def temporal_block(layers, q, t):
            for mha, n1, ffn, n2 in layers:
                q = n1(q + mha(q, t, t, need_weights=False, attn_mask=mask)[0])
                q = n2(q + ffn(q))
            return q

        skips = []
        for tl, enc, down, pal, pen in zip(
            self.temporal_attentions_en, self.encoders, self.downsamples, self.pose_attn_en, self.pose_en
        ):
            h, w = q.shape[2:4]
            pq = pose_block(pal, pq, pt, q, True)
            pq, pt = pen(pq), pen(pt)
            qs, ts = rearrange(q, "b f h w c -> (b h w) f c"), rearrange(t, "b f h w c -> (b h w) f c")
            qs = temporal_block(tl, qs, ts)
            q = enc(rearrange(qs, "(b h w) f c -> (b f) c h w", b=B, h=h, w=w))
            t = enc(rearrange(ts, "(b h w) f c -> (b f) c h w", b=B, h=h, w=w))
            skips.append((q, t, pq, pt))
            q = rearrange(down(q), "(b f) c h w -> b f h w c", b=B)
            t = rearrange(down(t), "(b f) c h w -> b f h w c", b=B)
        q = self.mid(rearrange(q, "b f h w c -> (b f) c h w"))
        t = self.mid(rearrange(t, "b f h w c -> (b f) c h w"))
        pq, pt = self.pose_mid(pq), self.pose_mid(pt)
        for tl, dec, up, (sq, st, spq, spt), pal, pde, pup in zip(
            self.temporal_attentions_de,
            self.decoders,
            self.upsamples,
            skips[::-1],
            self.pose_attn_de,
            self.pose_de,
            self.pose_up,
        ):
            q, t = up(q), up(t)
            dx, dy = sq.shape[2] - q.shape[2], sq.shape[3] - q.shape[3]
            q = nn.functional.pad(q, (dx // 2, dx - dx // 2, dy // 2, dy - dy // 2))
            t = nn.functional.pad(t, (dx // 2, dx - dx // 2, dy // 2, dy - dy // 2))
            q, t = torch.cat([q, sq], 1), torch.cat([t, st], 1)
            h, w = q.shape[-2:]
            qs = temporal_block(
                tl, rearrange(q, "(b f) c h w -> (b h w) f c", b=B), rearrange(t, "(b f) c h w -> (b h w) f c", b=B)
            )
            q = rearrange(qs, "(b h w) f c -> (b f) c h w", b=B, h=h, w=w)
            pq, pt = torch.cat([pup(pq), spq], 2), torch.cat([pup(pt), spt], 2)
            pq = pose_block(pal, pq, pt, q, False)
            pq, pt = pde(pq), pde(pt)
            q, t = dec(q), dec(t)
        return rearrange(self.conv_out(q), "(b f) c h w -> b f c h w", b=B), self.pose_out(pq)


class ReferenceWorldModel(nn.Module):
    """transformer + pose_encoder + pose_decoder in OccWorld's TransVQVAE naming (no VAE)."""

    def __init__(self, C=16, H=8, W=8, channels=(16, 32, 64), layers=1, pose_layers=1, heads=2, frames=15, codebook=32):
        super().__init__()
        self.transformer = ReferenceTransformer(C, H, W, channels, layers, pose_layers, heads, frames, codebook)
        self.pose_encoder = nn.Module()
        self.pose_encoder.pose_encoder = nn.Sequential(nn.Linear(5, C), nn.ReLU(True), nn.Linear(C, C))
        self.pose_decoder = nn.Module()
        self.pose_decoder.pose_decoder = nn.Sequential(nn.Linear(C, C), nn.ReLU(True), nn.Linear(C, 6))

    def forward(self, codes, rel_poses, commands):
        pose_tokens = self.pose_encoder.pose_encoder(torch.cat([rel_poses, commands], -1))
        logits, pose = self.transformer(codes, pose_tokens)
        return logits, self.pose_decoder.pose_decoder(pose).reshape(*pose.shape[:-1], 3, 2)


# ---- the VQ-VAE, formula for formula -------------------------------------------------------------


def nonlinearity(x):
    return x * torch.sigmoid(x)


def reference_resnet_block(m, x):
    h = m.conv1(nonlinearity(m.norm1(x)))
    h = m.conv2(m.dropout(nonlinearity(m.norm2(h))))
    if m.conv1.in_channels != m.conv1.out_channels:
        x = m.nin_shortcut(x)
    return x + h


def reference_attn_block(m, x):
    h_ = m.norm(x)
    q, k, v = m.q(h_), m.k(h_), m.v(h_)
    b, c, h, w = q.shape
    q = q.reshape(b, c, h * w).permute(0, 2, 1)  # b, hw, c
    k = k.reshape(b, c, h * w)  # b, c, hw
    w_ = torch.bmm(q, k) * (int(c) ** (-0.5))
    w_ = F.softmax(w_, dim=2)
    v = v.reshape(b, c, h * w)
    w_ = w_.permute(0, 2, 1)
    h_ = torch.bmm(v, w_).reshape(b, c, h, w)
    return x + m.proj_out(h_)


def _reference_level(level, h):
    for i, block in enumerate(level.block):
        h = reference_resnet_block(block, h)
        if len(level.attn):
            h = reference_attn_block(level.attn[i], h)
    return h


def _reference_mid(mid, h):
    return reference_resnet_block(mid.block_2, reference_attn_block(mid.attn_1, reference_resnet_block(mid.block_1, h)))


def reference_encoder(m, x):
    h = m.conv_in(x)
    for level in m.down:
        h = _reference_level(level, h)
        if hasattr(level, "downsample"):
            h = level.downsample.conv(h)
    return m.conv_out(nonlinearity(m.norm_out(_reference_mid(m.mid, h))))


def reference_decoder(m, z, sizes):
    h = _reference_mid(m.mid, m.conv_in(z))
    for i in reversed(range(len(m.up))):
        h = _reference_level(m.up[i], h)
        if i != 0:  # official: nearest x2, then pad to the skip size (no pad for even sizes)
            h = F.interpolate(h, scale_factor=2.0, mode="nearest")
            assert tuple(h.shape[2:]) == tuple(sizes[i - 1])
            h = m.up[i].upsample.conv(h)
    return m.conv_out(nonlinearity(m.norm_out(h)))
