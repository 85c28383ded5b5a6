"""MT-Track: the network of ``shared/design/model-spec.md`` and its two ways to run.

- ``forward_clip``: the training forward over a clip (template, L previous search frames, the
  current search frame), the backbone running the whole clip as one batch.
- ``embed_template`` / ``correlate`` / ``refine``: the tracking steps, every piece of temporal state
  an explicit tensor in and out. These are what the exporter traces into the three ONNX graphs.

Running the steps frame by frame over a clip gives ``forward_clip``'s output for its last frame.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from mtt_runtime.constants import TrackingConstants

from .backbone import TemporalAlexNet
from .config import ModelConfig
from .correlation import (
    MultiTemplateFusion,
    correlation_head,
    depthwise_correlation,
    roi_window,
)
from .transformer import MutualTransformer

TEMPLATE_SIZE = 127
SEARCH_SIZE = 287
FEATURE_STRIDE = 8


def _conv_bn_relu(channels: int) -> list[nn.Module]:
    return [
        nn.Conv2d(channels, channels, kernel_size=3, padding=1),
        nn.BatchNorm2d(channels),
        nn.ReLU(inplace=True),
    ]


class Grader(nn.Module):
    """Everything after the backbone: temporal correlation, mutual transformer, heads."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        feat, dim = config.feature_channels, config.corr_channels
        self.mtf = MultiTemplateFusion(feat, config.memory_length)
        self.conv2 = correlation_head(feat, dim)
        self.transformer = MutualTransformer(
            dim, config.num_heads, config.decoder_layers, config.filter_reduction
        )
        loc_layers: list[nn.Module] = []
        cls_layers: list[nn.Module] = []
        for _ in range(config.head_convs):
            loc_layers += _conv_bn_relu(dim)
            cls_layers += _conv_bn_relu(dim)
        loc_layers.append(nn.Conv2d(dim, 4, kernel_size=3, padding=1))
        # TCTrack's layout: convloc ends in the 4-channel conv, convcls feeds cls1 and cls2.
        self.convloc = nn.Sequential(*loc_layers)
        self.convcls = nn.Sequential(*cls_layers)
        self.cls1 = nn.Conv2d(dim, 2, kernel_size=3, padding=1)
        self.cls2 = nn.Conv2d(dim, 1, kernel_size=3, padding=1)
        for module in (self.conv2, self.convloc, self.convcls, self.cls1, self.cls2):
            for layer in module.modules():
                if isinstance(layer, nn.Conv2d):
                    nn.init.normal_(layer.weight, std=0.01)  # TCTrack's head init

    def correlation_map(self, feature: Tensor, template: Tensor) -> Tensor:
        """(N,C,26,26) search feature x (N,C,6,6) template -> (N,d,11,11) correlation map."""
        return self.conv2(depthwise_correlation(feature, template))

    def heads(self, refined: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(N,d,11,11) -> cls logits (N,2,..), quality logit (N,1,..), loc (N,4,..)."""
        cls_feat = self.convcls(refined)
        return self.cls1(cls_feat), self.cls2(cls_feat), self.convloc(refined)


# Reshapes spell out every axis but the batch as a Python int (and the batch as -1), so the
# traced graph carries constant target shapes and ONNX shape inference resolves them statically.
def to_tokens(corr_map: Tensor) -> Tensor:
    """(N, d, H, W) -> (N, H*W, d)."""
    d, h, w = (int(v) for v in corr_map.shape[1:])
    return corr_map.reshape(-1, d, h * w).transpose(1, 2)


def from_tokens(tokens: Tensor, height: int, width: int) -> Tensor:
    """(N, H*W, d) -> (N, d, H, W)."""
    return tokens.transpose(1, 2).reshape(-1, int(tokens.shape[2]), height, width)


def push_memory(memory: Tensor, descriptor: Tensor, update: Tensor) -> Tensor:
    """Where ``update`` (N,) is true, drop the oldest of (N,M,C) and append descriptor (N,C)."""
    pushed = torch.cat([memory[:, 1:], descriptor[:, None]], dim=1)
    return torch.where(update[:, None, None], pushed, memory)


class MTTrack(nn.Module):
    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.backbone = TemporalAlexNet(self.config.backbone_channels)
        self.grader = Grader(self.config)

    # Geometry that follows from the network (spec: "Geometry").
    @property
    def feature_size(self) -> int:
        return _feature_size(SEARCH_SIZE)

    @property
    def template_feature_size(self) -> int:
        return _feature_size(TEMPLATE_SIZE)

    @property
    def feature_offset(self) -> float:
        """Search-crop pixel of the first feature cell's centre (43 at full size)."""
        return (SEARCH_SIZE - 1 - FEATURE_STRIDE * (self.feature_size - 1)) / 2.0

    def roi(self, feature: Tensor, centers: Tensor) -> Tensor:
        """Template-sized window of (N,C,26,26) around centres (N,2) in search-crop pixels."""
        return roi_window(
            feature, centers, self.template_feature_size, FEATURE_STRIDE, self.feature_offset
        )

    def _initial_memory(self, feature0: Tensor) -> tuple[Tensor, Tensor]:
        """Memory of the first frame: 3 copies of GAP(centre window), T_prev = centre window."""
        k = self.template_feature_size
        start = (self.feature_size - k) // 2
        window = feature0[:, :, start : start + k, start : start + k]
        descriptor = window.mean(dim=(2, 3))
        memory = descriptor[:, None, :].expand(-1, self.config.memory_length, -1).contiguous()
        return memory, window

    # ---- tracking steps (traced by the exporter) ----
    def embed_template(
        self, template_crop: Tensor, first_search_crop: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """-> T_0, backbone state (2 tensors), MTF memory, T_prev, history H_0 (tokens)."""
        template, _ = self.backbone.step(template_crop, None)  # the template never advances
        feature0, (state1, state2) = self.backbone.step(first_search_crop, None)
        memory, previous = self._initial_memory(feature0)
        history = to_tokens(self.grader.correlation_map(feature0, template))
        return template, state1, state2, memory, previous, history

    def correlate(
        self,
        search_crop: Tensor,
        state1: Tensor,
        state2: Tensor,
        template: Tensor,
        memory: Tensor,
        previous: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> correlation map M_t, search feature F_t, next backbone state (2 tensors)."""
        feature, (state1, state2) = self.backbone.step(search_crop, (state1, state2))
        fused = self.grader.mtf(template, memory, previous)
        return self.grader.correlation_map(feature, fused), feature, state1, state2

    def refine(self, corr_map: Tensor, history: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> cls logits, quality logit, loc, next history H_t (tokens)."""
        h, w = int(corr_map.shape[2]), int(corr_map.shape[3])  # static: constants when traced
        refined, history = self.grader.transformer(to_tokens(corr_map), history)
        cls, quality, loc = self.grader.heads(from_tokens(refined, h, w))
        return cls, quality, loc, history

    def update_memory(
        self, memory: Tensor, previous: Tensor, feature: Tensor, centers: Tensor, update: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The tau rule's effect, where ``update`` (N,) is true: T_prev := roi, push GAP(roi)."""
        window = self.roi(feature, centers)
        memory = push_memory(memory, window.mean(dim=(2, 3)), update)
        previous = torch.where(update[:, None, None, None], window, previous)
        return memory, previous

    # ---- training forward ----
    def forward_clip(
        self,
        template_crop: Tensor,
        search_clip: Tensor,
        roi_centers: Tensor | None = None,
        update: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Head maps for the last frame of a clip.

        template_crop (N,3,127,127); search_clip (N,T,3,287,287) with frame 0 the first search
        frame (it starts the track), frames 1..T-2 the other previous frames, frame T-1 the
        current one. roi_centers (N,T-2,2): where the target is in frames 1..T-2 (search-crop
        pixels; default the crop centre); update (N,T-2) bool: whether each of those frames
        feeds the MTF memory (default: all, as in training every previous frame is reliable).
        """
        n, t = search_clip.shape[:2]
        if t < 2:
            raise ValueError("a clip needs at least a first frame and a current frame")
        if roi_centers is None:
            centre = (SEARCH_SIZE - 1) / 2.0
            roi_centers = search_clip.new_full((n, t - 2, 2), centre)
        if update is None:
            update = torch.ones(n, t - 2, dtype=torch.bool, device=search_clip.device)
        template, _ = self.backbone.step(template_crop, None)
        features = self.backbone.sequence(search_clip)
        memory, previous = self._initial_memory(features[:, 0])
        history = to_tokens(self.grader.correlation_map(features[:, 0], template))
        for i in range(1, t):
            fused = self.grader.mtf(template, memory, previous)
            corr_map = self.grader.correlation_map(features[:, i], fused)
            if i == t - 1:
                cls, quality, loc, _ = self.refine(corr_map, history)
                return cls, quality, loc
            _, _, _, history = self.refine(corr_map, history)
            memory, previous = self.update_memory(
                memory, previous, features[:, i], roi_centers[:, i - 1], update[:, i - 1]
            )
        raise AssertionError("unreachable")


def _feature_size(crop: int) -> int:
    """Backbone output side for a crop side (conv11/2, pool3/2, conv5, pool3/2, conv3, 2x conv3)."""
    s = (crop - 11) // 2 + 1
    s = (s - 3) // 2 + 1
    s = s - 4
    s = (s - 3) // 2 + 1
    return s - 2 - 2 - 2


def tracking_constants(model: MTTrack, **overrides: float) -> TrackingConstants:
    """The runtime constants that follow from the network's geometry; the tracker's choices
    keep their defaults unless ``overrides`` sets them."""
    return TrackingConstants(
        template_size=TEMPLATE_SIZE,
        search_size=SEARCH_SIZE,
        feature_stride=FEATURE_STRIDE,
        feature_offset=int(model.feature_offset),
        feature_size=model.feature_size,
        roi_size=model.template_feature_size,
        memory_length=model.config.memory_length,
    ).replace(**overrides)
