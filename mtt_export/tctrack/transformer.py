"""TCTrack's temporal contextual transformer (``Transformertime``), keys ``grader.transformer.*``.

Tokens here are batch first, (N, L, d) with L = 121 cells of the 11x11 map; TCTrack runs them
sequence first, (L, b, d), one target at a time. Where TCTrack reinterprets a sequence-first
tensor with ``.view(b, c, h, w)`` (a reshape of its memory, not a transpose), this module does
the same reshape on each target's (L, d) block, which is what TCTrack computes at b = 1.

Modules TCTrack declares but never calls (``cross_attn``, ``norm0`` of the encoder layer,
``multihead_attn2`` and ``norm3`` of the decoder layers) are kept: its checkpoints hold them.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class Attention(nn.MultiheadAttention):
    """nn.MultiheadAttention (same parameters and keys) on batch-first tokens, static reshapes.

    A subclass so that thop, which does not look inside nn.MultiheadAttention, counts it as it
    counted TCTrack's (not at all). No masks, no dropout (tracking runs in eval mode).
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__(dim, heads, batch_first=True)

    def _split(self, x: Tensor) -> Tensor:
        return x.reshape(-1, int(x.shape[1]), self.num_heads, self.head_dim).transpose(1, 2)

    def forward(self, query: Tensor, key: Tensor, value: Tensor) -> Tensor:  # type: ignore[override]
        dim = self.embed_dim
        w, b = self.in_proj_weight, self.in_proj_bias
        q = nn.functional.linear(query, w[:dim], b[:dim])
        k = nn.functional.linear(key, w[dim : 2 * dim], b[dim : 2 * dim])
        v = nn.functional.linear(value, w[2 * dim :], b[2 * dim :])
        scores = torch.matmul(self._split(q), self._split(k).transpose(-1, -2))
        attn = torch.softmax(scores / math.sqrt(self.head_dim), dim=-1)
        merged = torch.matmul(attn, self._split(v)).transpose(1, 2)
        return self.out_proj(merged.reshape(-1, int(query.shape[1]), dim))


class TemporalModulation(nn.Module):
    """TCTrack's ``TIF``: ``x + gamma * (conv1([x ; y]) * ww(y)) * x`` on (N, C, H, W) maps."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(nn.ConvTranspose2d(2 * channels, channels, kernel_size=1))
        self.conv2 = nn.Sequential(
            nn.Conv2d(channels, channels, kernel_size=3, stride=3),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )
        self.avg_pool = nn.AdaptiveAvgPool2d(1)
        self.linear1 = nn.Conv2d(channels, channels // 6, 1, bias=False)
        self.linear2 = nn.Conv2d(channels // 6, channels, 1, bias=False)
        # Zero at initialisation (TCTrack's): an untrained modulation passes x through.
        self.gamma = nn.Parameter(torch.zeros(1))
        self.activation = nn.ReLU(inplace=True)
        self.dropout = nn.Dropout()

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        squeeze = self.avg_pool(self.conv2(y))
        ww = self.linear2(self.dropout(self.activation(self.linear1(squeeze))))
        weight = self.conv1(torch.cat([x, y], dim=1)) * ww
        return x + self.gamma * weight * x


class EncoderLayer(nn.Module):
    """Attention of the previous context over the current map, self-attention, modulation."""

    def __init__(self, dim: int, heads: int, feedforward: int) -> None:
        super().__init__()
        self.self_attn1 = Attention(dim, heads)
        self.self_attn2 = Attention(dim, heads)
        self.self_attn3 = Attention(dim, heads)
        self.modulation = TemporalModulation(feedforward // 2)
        self.cross_attn = Attention(dim, heads)  # in the checkpoints, never called
        self.norm0 = nn.LayerNorm(dim)  # in the checkpoints, never called
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)

    def forward(self, src: Tensor, context: Tensor) -> Tensor:
        """src, context (N, L, d) -> (N, L, d)."""
        tokens, dim = int(src.shape[1]), int(src.shape[2])
        side = math.isqrt(tokens)
        s1 = self.norm1(src + self.self_attn1(context, src, src))
        s2 = self.norm2(s1 + self.self_attn2(s1, s1, s1))
        # TCTrack's .view(b, c, h, w) of sequence-first tokens: each target's (L, d) block
        # reread as (d, h, w). The result goes back to tokens by a true transpose.
        modulated = self.modulation(s2.reshape(-1, dim, side, side),
                                    s1.reshape(-1, dim, side, side))
        src = modulated.reshape(-1, dim, tokens).transpose(1, 2)
        return self.norm3(src + self.self_attn3(src, src, src))


class DecoderLayer(nn.Module):
    """Self-attention, attention over the encoder's output, a feed-forward block."""

    def __init__(self, dim: int, heads: int, feedforward: int) -> None:
        super().__init__()
        self.self_attn = Attention(dim, heads)
        self.multihead_attn1 = Attention(dim, heads)
        self.multihead_attn2 = Attention(dim, heads)  # in the checkpoints, never called
        self.linear1 = nn.Linear(dim, feedforward)
        self.dropout = nn.Dropout()
        self.linear2 = nn.Linear(feedforward, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)  # in the checkpoints, never called
        self.norm4 = nn.LayerNorm(dim)

    def forward(self, tgt: Tensor, memory: Tensor) -> Tensor:
        tgt = self.norm1(tgt + self.self_attn(tgt, tgt, tgt))
        tgt = self.norm2(tgt + self.multihead_attn1(tgt, memory, memory))
        hidden = self.dropout(torch.relu(self.linear1(tgt)))
        return self.norm4(tgt + self.linear2(hidden))


class Encoder(nn.Module):
    def __init__(self, dim: int, heads: int, feedforward: int, layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(dim, heads, feedforward) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, src: Tensor, context: Tensor) -> Tensor:
        for layer in self.layers:
            src = layer(src, context)
        return self.norm(src)


class Decoder(nn.Module):
    def __init__(self, dim: int, heads: int, feedforward: int, layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(dim, heads, feedforward) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, tgt: Tensor, memory: Tensor) -> Tensor:
        for layer in self.layers:
            tgt = layer(tgt, memory)
        return self.norm(tgt)


class TemporalTransformer(nn.Module):
    """(current tokens, previous context tokens) -> (encoder output, decoder output).

    TCTrack: ``Transformertime(192, 6, 1, 2)`` with its default feed-forward width 384; the
    encoder output is the next frame's context, the decoder output the refined map.
    """

    def __init__(self, dim: int = 192, heads: int = 6, encoder_layers: int = 1,
                 decoder_layers: int = 2, feedforward: int = 384) -> None:
        super().__init__()
        self.encoder = Encoder(dim, heads, feedforward, encoder_layers)
        self.decoder = Decoder(dim, heads, feedforward, decoder_layers)
        for p in self.parameters():
            if p.dim() > 1:  # TCTrack's initialisation of every matrix
                nn.init.xavier_uniform_(p)

    def forward(self, src: Tensor, context: Tensor, tgt: Tensor) -> tuple[Tensor, Tensor]:
        memory = self.encoder(src, context)
        return memory, self.decoder(tgt, memory)
