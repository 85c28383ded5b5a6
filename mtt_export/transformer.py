"""The mutual transformer, keys ``grader.transformer.*``.

One encoder layer shared by the current and history branches, then decoder layers of a filter
and a mutual attention whose two branches share one similarity matrix per head.
Tokens are (N, L, d) with L = 121 cells of the 11x11 correlation map.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class SelfAttention(nn.MultiheadAttention):
    """nn.MultiheadAttention (same parameters and keys) computed with static reshapes.

    PyTorch's own forward reshapes with run-time sizes that ONNX shape inference cannot
    follow; this one spells every axis but the batch as a constant. It stays a subclass so
    that thop, which does not look inside nn.MultiheadAttention, keeps the paper's FLOPs
    convention. Self-attention only, batch first, no masks, no dropout.
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__(dim, heads, batch_first=True)

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        tokens, dim = int(x.shape[1]), int(x.shape[2])
        q, k, v = nn.functional.linear(x, self.in_proj_weight, self.in_proj_bias).chunk(3, dim=-1)

        def split(t: Tensor) -> Tensor:
            return t.reshape(-1, tokens, self.num_heads, self.head_dim).transpose(1, 2)

        attn = torch.softmax(
            torch.matmul(split(q), split(k).transpose(-1, -2)) / math.sqrt(self.head_dim), dim=-1
        )
        merged = torch.matmul(attn, split(v)).transpose(1, 2).reshape(-1, tokens, dim)
        return self.out_proj(merged)


class Encoder(nn.Module):
    """``x = LayerNorm(x + MHA(x, x, x))``, the same weights for both branches."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.attn = SelfAttention(dim, heads)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.norm(x + self.attn(x))


class Filter(nn.Module):
    """``w = sigmoid(W_b relu(W_a [c ; h]))`` per token, split into gates for c and h."""

    def __init__(self, dim: int, reduction: int) -> None:
        super().__init__()
        self.reduce = nn.Linear(2 * dim, dim // reduction)
        self.expand = nn.Linear(dim // reduction, 2 * dim)

    def forward(self, current: Tensor, history: Tensor) -> tuple[Tensor, Tensor]:
        hidden = torch.relu(self.reduce(torch.cat([current, history], dim=-1)))
        gates = torch.sigmoid(self.expand(hidden))
        gate_c, gate_h = gates.chunk(2, dim=-1)
        return current * gate_c, history * gate_h


class MutualAttention(nn.Module):
    """Both branches from one similarity ``A = (h Wq)(c Wk)^T / sqrt(d_head)`` per head.

    History branch: rows of A (history queries over current keys), values from c.
    Current branch: rows of A^T (current queries over history keys), values from h.
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = dim // heads
        self.query = nn.Linear(dim, dim)  # from the history
        self.key = nn.Linear(dim, dim)  # from the current map
        self.value_current = nn.Linear(dim, dim)
        self.value_history = nn.Linear(dim, dim)
        self.out_history = nn.Linear(dim, dim)
        self.out_current = nn.Linear(dim, dim)

    def split(self, x: Tensor) -> Tensor:
        # Static sizes but the batch (-1): constant reshape targets in the exported graph.
        return x.reshape(-1, int(x.shape[1]), self.heads, self.head_dim).transpose(1, 2)

    def merge(self, x: Tensor) -> Tensor:
        return x.transpose(1, 2).reshape(-1, int(x.shape[2]), self.heads * self.head_dim)

    def similarity(self, current: Tensor, history: Tensor) -> Tensor:
        """(N, heads, L_h, L_c) scaled dot products of history queries and current keys."""
        q = self.split(self.query(history))
        k = self.split(self.key(current))
        return torch.matmul(q, k.transpose(-1, -2)) / math.sqrt(self.head_dim)

    def forward(self, current: Tensor, history: Tensor) -> tuple[Tensor, Tensor]:
        """-> (update for the current branch, update for the history branch), before residual."""
        sim = self.similarity(current, history)
        values_c = self.split(self.value_current(current))
        to_history = torch.matmul(torch.softmax(sim, dim=-1), values_c)
        # The current branch attends with A^T: softmax over A's rows of each column.
        to_current = torch.matmul(
            torch.softmax(sim.transpose(-1, -2), dim=-1), self.split(self.value_history(history))
        )
        return self.out_current(self.merge(to_current)), self.out_history(self.merge(to_history))


class DecoderLayer(nn.Module):
    def __init__(self, dim: int, heads: int, reduction: int) -> None:
        super().__init__()
        self.filter = Filter(dim, reduction)
        self.attention = MutualAttention(dim, heads)
        self.norm_current = nn.LayerNorm(dim)
        self.norm_history = nn.LayerNorm(dim)

    def forward(self, current: Tensor, history: Tensor) -> tuple[Tensor, Tensor]:
        c_f, h_f = self.filter(current, history)
        d_c, d_h = self.attention(c_f, h_f)
        return self.norm_current(c_f + d_c), self.norm_history(h_f + d_h)


class MutualTransformer(nn.Module):
    """(current tokens, history tokens) -> (refined current map M*, next history H_t)."""

    def __init__(self, dim: int, heads: int, layers: int, reduction: int) -> None:
        super().__init__()
        self.encoder = Encoder(dim, heads)
        self.decoder = nn.ModuleList(DecoderLayer(dim, heads, reduction) for _ in range(layers))

    def forward(self, current: Tensor, history: Tensor) -> tuple[Tensor, Tensor]:
        # Both branches through the shared encoder as one batch.
        encoded = self.encoder(torch.cat([current, history], dim=0))
        c, h = encoded.split([current.shape[0], history.shape[0]], dim=0)
        for layer in self.decoder:
            c, h = layer(c, h)
        return c, h
