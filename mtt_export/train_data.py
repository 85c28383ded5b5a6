"""Training data: the options of a run, which generated sequences it draws, and how one sample
is cut from a sequence.

One sample: a template frame and a search clip of L + 1 frames (L = 3 previous frames and the
current one) from one sequence, the template at most ``max_gap`` frames from the current frame.
Search crops sit where tracking would put them: around the previous frame's target, with a
random shift and scale for a tracker's error (``TrainConfig.crops``), so the labels are not
always at the crop centre.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.crop import box_to_center, channel_mean, crop, crop_sides
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.realdata.stills import StillPair
from mtt_runtime.realdata.training import (
    ASPECT_CHANGE_SHARE,
    training_clip,
    training_still_pair,
)
from mtt_runtime.synthetic.clips import Clip, ClipSpec, generate_clip

from .config import ModelConfig

# Seeds of generated training sequences; evaluation suites must use seeds outside this range.
TRAIN_SEEDS = range(100_000, 200_000)


@dataclass
class TrainConfig:
    width: float = 0.25
    steps: int = 2000
    batch: int = 16
    previous_frames: int = 3  # L
    max_gap: int = 100  # template to current frame, at most (the paper)
    lr_start: float = 1e-2
    lr_end: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 1e-4
    clip_frames: int = 80
    pool: int = 48  # sequences held at once; a few are replaced every step
    refresh: int = 2
    shift: float = 0.25  # max crop-centre shift, as a fraction of the target size... in crop px
    # Search crop side jitter, log-uniform in [-j, j]: a tracker's size error. Narrow jitter
    # lets the network read the target's size off the crop's scale instead of measuring it; in
    # tracking that prior feeds back (a box too large gives a crop too large, which the network
    # answers with a box too large), so later phases widen it.
    scale_jitter: float = 0.15
    seed: int = 0
    # Which sequences to generate: "base" (the first demo phase) or "uav" (adds the suite's
    # conditions: tiny targets, blur, low resolution, darkness, aspect change, full occlusion
    # and leaving the view). Seeds still come from TRAIN_SEEDS.
    mix: str = "base"
    # Where the search crops sit. "tracking": each frame's crop is centred on the previous
    # frame's target, as a tracker's would be, so the network learns to find the target's
    # motion; ``skip_frames`` of the windows take every other frame (twice the motion).
    # "centred": each crop is centred on its own frame's target (the first demo phase).
    # Both add a random shift (``shift``) and scale, as a tracker's error would.
    crops: str = "tracking"
    skip_frames: float = 0.25
    log_every: int = 10
    save_every: int = 100
    # "auto": bf16 autocast where the CPU computes bf16 natively (about halves a step), else
    # fp32; "fp32" or "bf16" force one.
    precision: str = "auto"
    # Shares of the pool's sequences made of real imagery (``make data``'s train split): real
    # cut-outs over real photographs and video frames seen by a moving camera, and still pairs
    # (one photograph, the second view under a similarity and a photometric change). The rest
    # are generated from ``mix``.
    real_share: float = 0.0
    still_share: float = 0.0
    # Of the real sequences, the share that shows a large target (LARGE_TARGET_SIDES of the
    # short side) in a small frame, whose search crop is mostly padding beyond the frame.
    large_target_share: float = 0.0
    # Of the real sequences, the share whose target changes its aspect (as an object that
    # turns does); random_real_spec's draw, so 0.3 replays the earlier phases.
    aspect_change_share: float = ASPECT_CHANGE_SHARE
    # Of the real sequences, the share whose target and ground take other colours, and the
    # share whose target's colour moves toward its ground's (low contrast).
    recolour_share: float = 0.0
    camouflage_share: float = 0.0
    # Draw the real sequences from the train-only packages too (more photographs); off
    # replays the phases trained before those packages were added.
    train_only_sources: bool = False
    # Weight of the IoU loss against the classification and quality losses (both weigh 1).
    iou_weight: float = 1.0
    data_dir: str = ""  # the real imagery's folder; "" is $MTT_HOME/data

    def __post_init__(self) -> None:
        if self.mix not in SPEC_MIXES:
            raise InputError(f"unknown sequence mix {self.mix!r} (one of {', '.join(SPEC_MIXES)})")
        if not (0.0 <= self.real_share <= 1.0 and 0.0 <= self.still_share <= 1.0
                and self.real_share + self.still_share <= 1.0):
            raise InputError(f"--real-share {self.real_share} and --still-share "
                             f"{self.still_share}: each in 0..1, together at most 1")
        if not 0.0 <= self.large_target_share <= 1.0:  # also false for nan
            raise InputError(f"--large-target-share {self.large_target_share}: must lie in 0..1")
        for flag, share in (("--aspect-change-share", self.aspect_change_share),
                            ("--recolour-share", self.recolour_share),
                            ("--camouflage-share", self.camouflage_share)):
            if not 0.0 <= share <= 1.0:  # also false for nan
                raise InputError(f"{flag} {share}: must lie in 0..1")
        if not 0.0 < self.iou_weight < math.inf:
            raise InputError(f"--iou-weight {self.iou_weight}: must be positive and finite")
        if self.large_target_share and not self.real_share:
            raise InputError("--large-target-share is a share of the real sequences: it needs "
                             "--real-share above 0")
        if self.precision not in ("auto", "fp32", "bf16"):
            raise InputError(f"unknown precision {self.precision!r} (auto, fp32 or bf16)")
        if self.crops not in ("tracking", "centred"):
            raise InputError(f"unknown crop policy {self.crops!r} (tracking or centred)")
        if not 0.0 <= self.scale_jitter <= 1.0:  # also false for nan
            raise InputError(f"--scale-jitter {self.scale_jitter}: must lie in 0..1 (log scale)")
        # A window of L + 1 frames, plus the frame before it for tracking crops.
        if self.clip_frames < self.previous_frames + 2:
            raise InputError(f"clip_frames {self.clip_frames} is too short for L = "
                             f"{self.previous_frames} (at least {self.previous_frames + 2})")

    def model_config(self) -> ModelConfig:
        return ModelConfig() if self.width == 1.0 else ModelConfig.scaled(self.width)


def _random_spec(rng: np.random.Generator, frames: int, seed: int) -> ClipSpec:
    w = float(rng.uniform(14, 64))
    h = float(np.clip(w * rng.uniform(0.5, 2.0), 12, 80))
    return ClipSpec(
        frames=frames,
        target_size=(w, h),
        motion=str(rng.choice(["static", "smooth", "smooth", "fast"])),
        scale_change=float(rng.uniform(-0.4, 0.6)),
        distractor=bool(rng.random() < 0.5),
        camera_jitter=float(rng.uniform(0, 2)),
        camera_pan=float(rng.uniform(0, 80)),
        illumination_change=float(rng.uniform(0, 0.3)),
        occlusion=bool(rng.random() < 0.2),
        seed=seed,
    )


def _uav_spec(rng: np.random.Generator, frames: int, seed: int) -> ClipSpec:
    w = float(np.exp(rng.uniform(np.log(8), np.log(64))))
    h = float(np.clip(w * rng.uniform(0.5, 2.0), 6, 80))
    return ClipSpec(
        frames=frames,
        target_size=(w, h),
        motion=str(rng.choice(["static", "smooth", "smooth", "fast"])),
        scale_change=float(rng.uniform(-0.4, 0.6)),
        aspect_change=float(rng.uniform(-0.4, 0.6)) if rng.random() < 0.3 else 0.0,
        distractor=bool(rng.random() < 0.5),
        camera_jitter=float(rng.uniform(0, 2.5)),
        camera_pan=float(rng.uniform(0, 150)),
        illumination_change=float(rng.uniform(0, 0.7)),
        occlusion=bool(rng.random() < 0.2),
        full_occlusion=bool(rng.random() < 0.15),
        out_of_view=bool(rng.random() < 0.15),
        motion_blur=float(rng.uniform(0, 6)) if rng.random() < 0.3 else 0.0,
        downscale=int(rng.choice([1, 1, 1, 2, 3])),
        seed=seed,
    )


SPEC_MIXES: dict[str, Callable[[np.random.Generator, int, int], ClipSpec]] = {
    "base": _random_spec,
    "uav": _uav_spec,
}


# Of the real clips, the share at 176x144 with targets up to 0.45 of the frame's short side (a
# face in a car's webcam): the search crop is then larger than the frame, and the size answer
# must not grow into the padding.
SMALL_FRAME_SHARE = 0.2
# Target sides of the large-target sequences, as shares of a 176x144 frame's short side: from a
# fifth to two thirds (the real suites' large targets are 64 to 90 px there).
LARGE_TARGET_SIDES = (0.2, 0.65)


class SequencePool:
    """A rolling pool of training sequences (making one is cheap, memory is not).

    ``template_frames[i]`` lists the frames of ``clips[i]`` a template may come from (None:
    any that shows the whole target); a still pair's template is its first view only.
    """

    def __init__(self, cfg: TrainConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.clips: list[Clip] = []
        self.template_frames: list[np.ndarray | None] = []
        for _ in range(cfg.pool):
            clip, templates = self._new()
            self.clips.append(clip)
            self.template_frames.append(templates)

    def _new(self) -> tuple[Clip, np.ndarray | None]:
        cfg = self.cfg
        if cfg.real_share or cfg.still_share:  # no extra draw when only generated ones are asked
            kind = self.rng.random()
            data_dir = cfg.data_dir or None
            if kind < cfg.still_share:
                pair = training_still_pair(self.rng, data_dir,
                                           wide=cfg.train_only_sources)
                return still_clip(pair, cfg.previous_frames + 2), np.array([0])
            if kind < cfg.still_share + cfg.real_share:
                # Half as long as the generated ones: a real clip costs a few times more to make.
                frames = max(cfg.clip_frames // 2, cfg.previous_frames + 3)
                # No extra draw at share 0, so earlier phases replay as they ran.
                if cfg.large_target_share and self.rng.random() < cfg.large_target_share:
                    low, high = LARGE_TARGET_SIDES
                    view = {"width": 176, "height": 144, "min_side_share": low,
                            "max_side_share": high}
                elif self.rng.random() < SMALL_FRAME_SHARE:
                    # A small frame with a large target: its search crop overhangs the frame.
                    view = {"width": 176, "height": 144, "max_side_share": 0.45}
                else:
                    view = {}
                return training_clip(self.rng, data_dir, frames=frames,
                                     aspect_change_share=cfg.aspect_change_share,
                                     recolour_share=cfg.recolour_share,
                                     camouflage_share=cfg.camouflage_share,
                                     wide=cfg.train_only_sources, **view), None
        return self._generated(), None

    def _generated(self) -> Clip:
        seed = int(self.rng.integers(TRAIN_SEEDS.start, TRAIN_SEEDS.stop))
        for _ in range(100):
            spec = SPEC_MIXES[self.cfg.mix](self.rng, self.cfg.clip_frames, seed)
            try:
                return generate_clip(spec)
            except MttError:  # a random spec that does not fit the frame: draw another
                seed = int(self.rng.integers(TRAIN_SEEDS.start, TRAIN_SEEDS.stop))
        raise RuntimeError(f"100 random {self.cfg.mix!r} specs in a row did not fit a frame")

    def refresh(self) -> None:
        for _ in range(self.cfg.refresh):
            i = int(self.rng.integers(len(self.clips)))
            self.clips[i], self.template_frames[i] = self._new()


def still_clip(pair: StillPair, search_frames: int) -> Clip:
    """A still pair as a clip: the template view, then the search view ``search_frames``
    times (a target that does not move between the search frames)."""
    frames = [pair.template] + [pair.search] * search_frames
    boxes = np.stack([pair.template_box] + [pair.search_box] * search_frames).astype(np.float64)
    height, width = pair.template.shape[:2]
    spec = ClipSpec(frames=len(frames), width=width, height=height,
                    target_size=(max(float(pair.template_box[2]), 2.0),
                                 max(float(pair.template_box[3]), 2.0)))
    return Clip(frames=frames, boxes=boxes, attributes=[], spec=spec, drawn_boxes=boxes.copy())


@dataclass
class Batch:
    template: Tensor  # (B,3,127,127)
    search: Tensor  # (B,L+1,3,287,287)
    roi_centers: Tensor  # (B,L-1,2) target centre in frames 1..L-1, crop pixels
    target: Tensor  # (B,4) current frame's box x1,y1,x2,y2 in crop pixels


def _pick_frames(clip: Clip, length: int, max_gap: int, rng: np.random.Generator,
                 stride: int = 1, allowed_templates: np.ndarray | None = None,
                 ) -> tuple[int, int] | None:
    """A current frame whose window of ``length`` frames, ``stride`` apart and ending at it,
    all show the target (at least 3 px of it), and a template frame at most ``max_gap`` away
    that shows all of it (one of ``allowed_templates`` when given)."""
    boxes = clip.boxes
    drawn = clip.drawn_boxes if clip.drawn_boxes is not None else boxes
    seen = np.isfinite(boxes).all(axis=1) & (np.nan_to_num(boxes[:, 2:]) >= 3).all(axis=1)
    whole = seen & np.isclose(np.nan_to_num(boxes), drawn).all(axis=1)
    span = stride * (length - 1)
    window_seen = np.ones(max(0, len(seen) - span), dtype=bool)
    for j in range(length):
        window_seen &= seen[j * stride : j * stride + len(window_seen)]
    currents = np.flatnonzero(window_seen) + span
    if len(currents) == 0:
        return None
    current = int(currents[rng.integers(len(currents))])
    templates = np.flatnonzero(whole)
    if allowed_templates is not None:
        templates = np.intersect1d(templates, allowed_templates)
    templates = templates[np.abs(templates - current) <= max_gap]
    if len(templates) == 0:
        return None
    return current, int(templates[rng.integers(len(templates))])


def template_crop(clip: Clip, idx: int, c: TrackingConstants) -> np.ndarray:
    """Frame ``idx``'s template crop (3,127,127) on its true box, as the tracker's init cuts it."""
    cx, cy, w, h = box_to_center(tuple(clip.boxes[idx]))
    s_z, _, _ = crop_sides(w, h, c)
    frame = clip.frames[idx]
    return crop(frame, (cx, cy), s_z, c.template_size, channel_mean(frame))


def sample_batch(pool: SequencePool, cfg: TrainConfig, c: TrackingConstants) -> Batch:
    """``cfg.batch`` samples; see :class:`TrainConfig` ``crops`` for where the crops sit."""
    rng = pool.rng
    templates, searches, rois, targets = [], [], [], []
    length = cfg.previous_frames + 1
    tracking = cfg.crops == "tracking"
    # The head's cells span these crop pixels; a target beyond them cannot be labelled.
    reach = (c.head_offset, c.head_offset + c.head_stride * (c.score_size - 1))
    attempts = 0
    while len(templates) < cfg.batch:
        attempts += 1
        if attempts > 100 * cfg.batch:
            raise RuntimeError("no usable sample in the sequence pool: the targets are hidden "
                               "or out of the head's reach in every window tried")
        pick = int(rng.integers(len(pool.clips)))
        clip = pool.clips[pick]
        stride = 2 if tracking and rng.random() < cfg.skip_frames else 1
        # Tracking crops also need the frame before the window: its box places the first crop.
        picked = _pick_frames(clip, length + tracking, cfg.max_gap, rng, stride,
                              pool.template_frames[pick])
        if picked is None:  # the target is hidden too often in this clip: draw another
            continue
        current, t_idx = picked
        # Every random draw happens first, in a fixed order; the crops (the costly part) are
        # cut only for a sample that is kept.
        windows, roi = [], []
        for k, idx in enumerate(range(current - stride * (length - 1), current + 1, stride)):
            bx, by, bw, bh = box_to_center(tuple(clip.boxes[idx]))
            # Where the crop goes: the previous frame's box (tracking) or this frame's own.
            rx, ry, rw, rh = box_to_center(tuple(clip.boxes[idx - stride])) if tracking else (
                bx, by, bw, bh)
            _, s_x, scale = crop_sides(rw, rh, c)
            s_x *= float(np.exp(rng.uniform(-cfg.scale_jitter, cfg.scale_jitter)))
            scale = c.search_size / s_x
            # Shift the crop as a tracker's error would (crop pixels -> frame pixels).
            dx, dy = rng.uniform(-1, 1, size=2) * cfg.shift * c.search_size / 4
            ox, oy = rx + dx / scale, ry + dy / scale
            windows.append((idx, (ox, oy), s_x))
            in_crop = (c.search_center + (bx - ox) * scale, c.search_center + (by - oy) * scale)
            if 0 < k < length - 1:
                roi.append(in_crop)
        # The loop ended on the current frame: its box, in its crop, is the label.
        if not all(reach[0] <= v <= reach[1] for v in in_crop):  # moved out of reach: redraw
            continue
        half_w, half_h = bw * scale / 2, bh * scale / 2
        targets.append([in_crop[0] - half_w, in_crop[1] - half_h,
                        in_crop[0] + half_w, in_crop[1] + half_h])
        templates.append(template_crop(clip, t_idx, c))
        seq = [crop(clip.frames[idx], centre, side, c.search_size, channel_mean(clip.frames[idx]))
               for idx, centre, side in windows]
        searches.append(np.stack(seq))
        rois.append(np.array(roi, np.float32).reshape(-1, 2))
    return Batch(
        torch.from_numpy(np.stack(templates)),
        torch.from_numpy(np.stack(searches)),
        torch.from_numpy(np.stack(rois)),
        torch.tensor(targets, dtype=torch.float32),
    )
