"""TCTrack's test-time grader (``TCTtest``): correlation, temporal transformer, heads.

Keys ``grader.*`` as ``ModelBuilder_tctrack('test')`` saves them. The state it carries from
frame to frame, its ``memory``, is here ``context``: an (N, d, 11, 11) tensor, on the first frame
``conv1`` of the first search frame's correlation, afterwards the encoder output of the last
frame reread as TCTrack rereads it (see :meth:`TCTGrader.refine`).
"""

from __future__ import annotations

from torch import Tensor, nn

from ..correlation import correlation_head, depthwise_correlation
from .transformer import TemporalTransformer

CORR_CHANNELS = 192
FEATURE_CHANNELS = 256


def _head_convs(channels: int, count: int) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for _ in range(count):
        layers += [
            nn.Conv2d(channels, channels, kernel_size=3, padding=1),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        ]
    return layers


class TCTGrader(nn.Module):
    def __init__(self, feature_channels: int = FEATURE_CHANNELS,
                 channels: int = CORR_CHANNELS) -> None:
        super().__init__()
        # conv1 makes the first frame's context, conv2 every frame's correlation map.
        self.conv1 = correlation_head(feature_channels, channels)
        self.conv2 = correlation_head(feature_channels, channels)
        self.convloc = nn.Sequential(
            *_head_convs(channels, 4), nn.Conv2d(channels, 4, kernel_size=3, padding=1)
        )
        self.convcls = nn.Sequential(*_head_convs(channels, 4))
        self.transformer = TemporalTransformer(channels, 6, 1, 2)
        self.cls1 = nn.Conv2d(channels, 2, kernel_size=3, padding=1)
        self.cls2 = nn.Conv2d(channels, 1, kernel_size=3, padding=1)
        for module in (self.conv1, self.conv2, self.convloc, self.convcls, self.cls1, self.cls2):
            for layer in module.modules():
                if isinstance(layer, nn.Conv2d):
                    nn.init.normal_(layer.weight, std=0.01)  # TCTrack's head init

    def initial_context(self, feature: Tensor, template: Tensor) -> Tensor:
        """First search feature (N,C,26,26) x template (N,C,6,6) -> context (N,d,11,11)."""
        return self.conv1(depthwise_correlation(feature, template))

    def correlation_map(self, feature: Tensor, template: Tensor) -> Tensor:
        """Search feature x template -> correlation map (N,d,11,11)."""
        return self.conv2(depthwise_correlation(feature, template))

    def refine(self, corr_map: Tensor, context: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> cls logits (N,2,..), quality logit (N,1,..), loc (N,4,..), next context.

        The maps become tokens by a true transpose; the context by a plain reshape of each
        target's (d, L) block, exactly TCTrack's ``view(b, c, -1).permute(2, 0, 1)`` of what it
        stored. The next context is the encoder's (L, d) output per target reshaped to
        (d, h, w): TCTrack stores the sequence-first tensor and rereads it with that view, so
        from the second frame on its context is a reshuffled encoder output, and so is ours.
        """
        d, h, w = (int(v) for v in corr_map.shape[1:])
        tokens = corr_map.reshape(-1, d, h * w).transpose(1, 2)
        context_tokens = context.reshape(-1, d, h * w).transpose(1, 2)
        memory, refined = self.transformer(tokens, context_tokens, tokens)
        refined_map = refined.transpose(1, 2).reshape(-1, d, h, w)
        cls_feature = self.convcls(refined_map)
        return (
            self.cls1(cls_feature),
            self.cls2(cls_feature),
            self.convloc(refined_map),
            memory.reshape(-1, d, h, w),
        )
