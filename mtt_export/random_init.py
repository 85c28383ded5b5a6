"""A seeded random-weight MT-Track that is numerically sane, for trying the tools untrained.

A freshly built network fed raw 0..255 pixels with batch-norm statistics of 0 and 1 produces
activations in the thousands and a correlation in the 1e12s, and its zero-initialised temporal
parts (TAdaConv calibration, beta) compute nothing. Such a model is useless for checking an
export. This one has every parameter random, and batch-norm statistics measured on crops of a
generated clip, so every stage carries order-one signal; it tracks nothing in particular.
"""

from __future__ import annotations

import numpy as np
import torch

from mtt_runtime.crop import box_to_center, channel_mean, crop, crop_sides
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

from .batch_norm_stats import averaged_batch_norms
from .checkpoint import build_model, exercise_weights
from .config import ModelConfig
from .model import MTTrack, tracking_constants

HEAD_DAMPING = 3e-4


def clip_crops(
    model: MTTrack, clips: int = 4, frames: int = 4, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Template crops (B,3,127,127) and search clips (B,T,3,287,287) around generated targets."""
    c = tracking_constants(model)
    templates, searches = [], []
    for k in range(clips):
        clip = generate_clip(ClipSpec(frames=frames, seed=seed + k, distractor=True))
        cx, cy, w, h = box_to_center(tuple(clip.boxes[0]))
        s_z, s_x, _ = crop_sides(w, h, c)
        templates.append(crop(clip.frames[0], (cx, cy), s_z, c.template_size,
                              channel_mean(clip.frames[0])))
        seq = []
        for frame, box in zip(clip.frames, clip.boxes, strict=True):
            bx, by, bw, bh = box_to_center(tuple(box))
            seq.append(crop(frame, (bx, by), s_x, c.search_size, channel_mean(frame)))
        searches.append(np.stack(seq))
    return torch.from_numpy(np.stack(templates)), torch.from_numpy(np.stack(searches))


@torch.no_grad()
def calibrate_batchnorm(model: MTTrack, templates: torch.Tensor, searches: torch.Tensor) -> None:
    """Set every BatchNorm's running statistics to those of these crops."""
    # One batch: in train mode each layer normalises with this batch's statistics, so every
    # layer is measured on exactly the inputs it will see in eval mode on these crops.
    with averaged_batch_norms(model):
        model.forward_clip(templates, searches)


def seeded_random_model(seed: int = 0, config: ModelConfig | None = None) -> MTTrack:
    """Random weights everywhere (reproducible from ``seed``) and calibrated batch norms."""
    model = exercise_weights(build_model(seed=seed, config=config), seed=seed)
    templates, searches = clip_crops(model, seed=seed)
    calibrate_batchnorm(model, templates, searches)
    damp_heads(model)
    return model


@torch.no_grad()
def damp_heads(model: MTTrack, factor: float = HEAD_DAMPING) -> None:
    """Make the untrained heads gentle: small weights, a box bias of template size.

    A random network does not follow the target, so it moves the box by whatever its head
    says; with full-size random head weights that is tens of pixels a frame, driven by the
    crop's content, and two engines that differ in the sixth digit drift apart within a few
    frames (the map from box to next box expands differences). With the last convs' weights
    scaled down, the box drifts smoothly and a tiny difference stays tiny, so a 300-frame
    comparison of two engines measures the engines, not this chaos. The scores still depend
    on every state tensor (just with smaller swings).
    """
    model.grader.convloc[-1].weight.mul_(factor)
    # atanh(0.22) * 143 ~ 32 px a side: about the template-equivalent size (127 / 2 crop px
    # across), so an untrained box keeps roughly its size instead of collapsing.
    model.grader.convloc[-1].bias.fill_(0.22)
