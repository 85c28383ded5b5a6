"""Temporal correlation: Multi-Template Fusion, depth-wise correlation, the region of interest.

Keys ``grader.mtf.*`` and ``grader.conv2.*``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def depthwise_correlation(search: Tensor, kernel: Tensor) -> Tensor:
    """Per-target, per-channel cross-correlation: (N,C,H,W) x (N,C,k,k) -> (N,C,H-k+1,W-k+1).

    Written as a sum of shifted products rather than TCTrack's grouped conv (``groups=N*C``):
    the same numbers, but no graph attribute depends on N, and it costs k*k multiply-adds per
    output element, as the grouped conv does.
    """
    # int(): the spatial sizes are static, so the tracer records constant slices, not Shape ops.
    k_h, k_w = int(kernel.shape[2]), int(kernel.shape[3])
    out_h = int(search.shape[2]) - k_h + 1
    out_w = int(search.shape[3]) - k_w + 1
    out = search[:, :, :out_h, :out_w] * kernel[:, :, 0:1, 0:1]
    for i in range(k_h):
        for j in range(k_w):
            if i == 0 and j == 0:
                continue
            tap = kernel[:, :, i : i + 1, j : j + 1]
            out = out + search[:, :, i : i + out_h, j : j + out_w] * tap
    return out


class MultiTemplateFusion(nn.Module):
    """``T_t = T_0 + beta * (alpha_t * T_prev)``, ``alpha_t = W_1(concat of the memory)``."""

    def __init__(self, channels: int, memory_length: int) -> None:
        super().__init__()
        self.linear = nn.Linear(memory_length * channels, channels)
        # beta starts at 0 (the paper): an untrained MTF leaves the template as T_0.
        self.beta = nn.Parameter(torch.zeros(1))

    def forward(self, template: Tensor, memory: Tensor, previous: Tensor) -> Tensor:
        """template, previous (N,C,k,k); memory (N,M,C) oldest first -> fused template."""
        # -1 for the batch, a constant for the rest: a static reshape in the exported graph.
        alpha = self.linear(memory.reshape(-1, int(memory.shape[1]) * int(memory.shape[2])))
        return template + self.beta * (alpha[:, :, None, None] * previous)


def roi_window(feature: Tensor, centers: Tensor, size: int, stride: int, offset: float) -> Tensor:
    """The template-equivalent window of the target in a search feature, by bilinear sampling.

    feature (N,C,H,W); centers (N,2) as (cx, cy) in search-crop pixels. Sample (i, j) sits at
    feature coordinates ``((cx - offset)/stride - (size-1)/2 + i, ...)``; samples outside the map
    read zeros. At the crop centre it is exactly the centre slice of the map.
    """
    n, _, h, w = feature.shape
    steps = torch.arange(size, dtype=feature.dtype, device=feature.device) - (size - 1) / 2.0
    fx = (centers[:, 0:1] - offset) / stride + steps[None, :]  # (N, size) columns
    fy = (centers[:, 1:2] - offset) / stride + steps[None, :]  # (N, size) rows
    # grid_sample's align_corners=True maps -1..1 onto pixel centres 0..W-1.
    gx = fx / (w - 1) * 2.0 - 1.0
    gy = fy / (h - 1) * 2.0 - 1.0
    grid = torch.stack(
        [gx[:, None, :].expand(n, size, size), gy[:, :, None].expand(n, size, size)], dim=-1
    )
    return nn.functional.grid_sample(
        feature, grid, mode="bilinear", padding_mode="zeros", align_corners=True
    )


def correlation_head(channels_in: int, channels_out: int) -> nn.Sequential:
    """``conv2``: conv 3x3/2 pad 1 (no bias), BN, ReLU: 21x21 correlation -> 11x11 map."""
    return nn.Sequential(
        nn.Conv2d(channels_in, channels_out, kernel_size=3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(channels_out),
        nn.ReLU(inplace=True),
    )
