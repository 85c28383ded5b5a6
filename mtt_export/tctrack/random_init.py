"""A seeded random-weight TCTrack whose every part carries signal, for checking exports.

A freshly built TCTrack computes its temporal parts with zeros (identity TAdaConv calibration,
``gamma = 0`` in the modulation) and its attention is nearly uniform, so the context it carries
from frame to frame barely moves its outputs: a check on it could not see a wrong context. This
one has random calibration, a non-zero ``gamma``, sharpened attention, batch-norm statistics
measured on generated crops, and gentle box heads (as ``mtt_export.random_init`` explains).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from mtt_runtime.crop import box_to_center, channel_mean, crop, crop_sides
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

from ..random_init import HEAD_DAMPING
from .model import SEARCH_SIZE, TEMPLATE_SIZE, TCTrack
from .settings import tctrack_constants
from .transformer import Attention

ATTENTION_GAIN = 4.0  # query/key weights times this: peaked, context-dependent attention


def build_tctrack(seed: int | None = None) -> TCTrack:
    """A freshly initialised TCTrack in eval mode; a seed makes the weights reproducible."""
    if seed is None:
        return TCTrack().eval()
    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        return TCTrack().eval()
    finally:
        torch.random.set_rng_state(state)


@torch.no_grad()
def exercise_tctrack(model: TCTrack, seed: int = 0) -> TCTrack:
    """Random values for the zero-initialised parts, and attention that depends on its query."""
    gen = torch.Generator().manual_seed(seed)
    for conv in (model.backbone.temporalconv1, model.backbone.temporalconv2):
        for sub in (conv.temporalconv, conv.fc):
            fan_in = sub.weight[0].numel()
            sub.weight.copy_(torch.randn(sub.weight.shape, generator=gen) / math.sqrt(fan_in))
            sub.bias.copy_(torch.randn(sub.bias.shape, generator=gen) * 0.05)
    model.grader.transformer.encoder.layers[0].modulation.gamma.fill_(0.5)
    for module in model.grader.transformer.modules():
        if isinstance(module, Attention):
            module.in_proj_weight[: 2 * module.embed_dim].mul_(ATTENTION_GAIN)
    return model


def generated_crops(clips: int = 4, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Template crops (B,3,127,127) and two search frames (B,2,3,287,287) of generated clips."""
    c = tctrack_constants()
    templates, searches = [], []
    for k in range(clips):
        clip = generate_clip(ClipSpec(frames=2, seed=seed + k, distractor=True))
        cx, cy, w, h = box_to_center(tuple(clip.boxes[0]))
        s_z, s_x, _ = crop_sides(w, h, c)
        fill = channel_mean(clip.frames[0])
        templates.append(crop(clip.frames[0], (cx, cy), s_z, TEMPLATE_SIZE, fill))
        searches.append(np.stack([crop(f, (cx, cy), s_x, SEARCH_SIZE, fill) for f in clip.frames]))
    return torch.from_numpy(np.stack(templates)), torch.from_numpy(np.stack(searches))


@torch.no_grad()
def calibrate_tctrack_batchnorm(model: TCTrack, seed: int = 0) -> None:
    """Every BatchNorm's running statistics from one tracking step on generated crops."""
    templates, searches = generated_crops(seed=seed)
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for bn in norms:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative: each layer's statistics over what it saw
        bn.train()  # only the norms: dropout stays off
    # In train mode each norm normalises with the statistics of the batch it sees, so each is
    # measured on exactly the inputs it will see in eval mode on these crops.
    template, s1, s2, context = model.embed_template(templates, searches[:, 0])
    corr_map, _, _ = model.correlate(searches[:, 1], s1, s2, template)
    model.refine(corr_map, context)
    for bn in norms:
        bn.momentum = 0.1
    model.eval()


def seeded_random_tctrack(seed: int = 0) -> TCTrack:
    """Random weights everywhere (reproducible from ``seed``) and calibrated batch norms."""
    model = exercise_tctrack(build_tctrack(seed), seed=seed)
    calibrate_tctrack_batchnorm(model, seed=seed)
    with torch.no_grad():
        model.grader.convloc[-1].weight.mul_(HEAD_DAMPING)
        model.grader.convloc[-1].bias.fill_(0.22)  # about a template-sized box, as for MT-Track
    return model
