"""TemporalAlexNet with online TAdaConv (TCTrack's backbone), keys ``backbone.*``.

Two ways to run it: ``step`` for tracking (one frame, the temporal state passed explicitly) and
``sequence`` for training (a clip of frames in one batch). Both compute the same function: the
clip form pads the descriptor sequence causally with its first frame, exactly as the online form
starts from ``[d_0, d_0, d_0]``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class TAdaConv2d(nn.Module):
    """A 3x3 conv whose input-channel weights are calibrated by the last three frame descriptors.

    The calibration ``W * (1 + s)`` scales input channels, so the layer is computed as the exact
    equivalent ``conv(x * (1 + s), W) + b * (1 + f)``: a static conv on a channel-scaled input,
    which exports with a dynamic batch axis (a per-sample grouped conv would bake N into ``group``).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        # TCTrack's parameter layout, so its checkpoints load unchanged.
        self.weight = nn.Parameter(
            torch.empty(1, 1, out_channels, in_channels, kernel_size, kernel_size)
        )
        self.bias = nn.Parameter(torch.empty(1, 1, out_channels))
        self.temporalconv = nn.Conv3d(in_channels, in_channels, (3, 1, 1))
        self.fc = nn.Conv3d(in_channels, 1, (3, 1, 1))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The calibration starts as the identity (TCTrack zero-initialises both Conv3d), so an
        # untrained TAdaConv is a plain conv; the static weights take nn.Conv2d's default init.
        nn.init.kaiming_uniform_(self.weight.view(self.out_channels, -1), a=math.sqrt(5))
        bound = 1.0 / math.sqrt(self.in_channels * self.kernel_size**2)
        nn.init.uniform_(self.bias, -bound, bound)
        for conv in (self.temporalconv, self.fc):
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)

    def calibrate(self, descriptors: Tensor) -> tuple[Tensor, Tensor]:
        """(N, Cin, T + 2) descriptor sequence -> per-frame scales s (N, Cin, T), f (N, 1, T)."""
        seq = descriptors[:, :, :, None, None]
        s = self.temporalconv(seq)[:, :, :, 0, 0]
        f = self.fc(seq)[:, :, :, 0, 0]
        return s, f

    def calibrated_conv(self, x: Tensor, s: Tensor, f: Tensor) -> Tensor:
        """x (B, Cin, H, W), s (B, Cin), f (B, 1) -> conv(x * (1 + s), W) + b * (1 + f)."""
        scaled = x * (1.0 + s)[:, :, None, None]
        out = nn.functional.conv2d(scaled, self.weight[0, 0])
        return out + (self.bias[0, 0][None, :] * (1.0 + f))[:, :, None, None]

    def step(self, x: Tensor, state: Tensor | None) -> tuple[Tensor, Tensor]:
        """One frame. ``state`` (N, Cin, 2) holds ``d_{t-2}, d_{t-1}``; None means a first frame."""
        d = x.mean(dim=(2, 3))[:, :, None]
        history = torch.cat([d, d, d], dim=2) if state is None else torch.cat([state, d], dim=2)
        s, f = self.calibrate(history)
        return self.calibrated_conv(x, s[:, :, 0], f[:, :, 0]), history[:, :, 1:]

    def sequence(self, x: Tensor) -> Tensor:
        """A clip (N, T, Cin, H, W) in one batch -> (N, T, Cout, H', W')."""
        n, t = x.shape[:2]
        d = x.mean(dim=(3, 4)).transpose(1, 2)  # (N, Cin, T)
        history = torch.cat([d[:, :, :1], d[:, :, :1], d], dim=2)
        s, f = self.calibrate(history)
        flat = x.reshape(n * t, *x.shape[2:])
        s_flat = s.transpose(1, 2).reshape(n * t, -1)
        f_flat = f.transpose(1, 2).reshape(n * t, 1)
        out = self.calibrated_conv(flat, s_flat, f_flat)
        return out.reshape(n, t, *out.shape[1:])


BackboneState = tuple[Tensor, Tensor]
"""The last two descriptors of each TAdaConv layer: ((N, C3, 2), (N, C4, 2))."""


class TemporalAlexNet(nn.Module):
    """AlexNet blocks 1-3, then two online TAdaConv layers (total stride 8)."""

    def __init__(self, channels: tuple[int, int, int, int, int] = (96, 256, 384, 384, 256)):
        super().__init__()
        c1, c2, c3, c4, c5 = channels
        self.block1 = nn.Sequential(
            nn.Conv2d(3, c1, kernel_size=11, stride=2),
            nn.BatchNorm2d(c1),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.ReLU(inplace=True),
        )
        self.block2 = nn.Sequential(
            nn.Conv2d(c1, c2, kernel_size=5),
            nn.BatchNorm2d(c2),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.ReLU(inplace=True),
        )
        self.block3 = nn.Sequential(
            nn.Conv2d(c2, c3, kernel_size=3),
            nn.BatchNorm2d(c3),
            nn.ReLU(inplace=True),
        )
        self.temporalconv1 = TAdaConv2d(c3, c4)
        self.b_f1 = nn.Sequential(nn.BatchNorm2d(c4), nn.ReLU(inplace=True))
        self.temporalconv2 = TAdaConv2d(c4, c5)
        self.b_f2 = nn.BatchNorm2d(c5)

    def spatial(self, x: Tensor) -> Tensor:
        return self.block3(self.block2(self.block1(x)))

    def step(self, x: Tensor, state: BackboneState | None) -> tuple[Tensor, BackboneState]:
        """One frame per target. ``state=None`` starts a track (and embeds a template)."""
        s1, s2 = (None, None) if state is None else state
        y, n1 = self.temporalconv1.step(self.spatial(x), s1)
        y, n2 = self.temporalconv2.step(self.b_f1(y), s2)
        return self.b_f2(y), (n1, n2)

    def sequence(self, x: Tensor) -> Tensor:
        """A clip (N, T, 3, H, W) -> features (N, T, C, h, w), frame 0 starting the track."""
        n, t = x.shape[:2]
        y = self.spatial(x.reshape(n * t, *x.shape[2:]))
        y = self.temporalconv1.sequence(y.reshape(n, t, *y.shape[1:]))
        y = self.b_f1(y.reshape(n * t, *y.shape[2:]))
        y = self.temporalconv2.sequence(y.reshape(n, t, *y.shape[1:]))
        y = self.b_f2(y.reshape(n * t, *y.shape[2:]))
        return y.reshape(n, t, *y.shape[1:])
