"""Does a checkpoint measure the target's size, or read it off the search crop's scale?

A tracker sizes its search crop from its current box estimate. If the network's size answer
follows the crop's scale instead of the target, an estimate that is too large gives a crop that
is too large, which the network answers with a box that is too large again: the error feeds on
itself. This check cuts search windows on the true target, every crop side multiplied by
``exp(j)`` for a few scale errors ``j``, and reports the median log ratio of the predicted to the
true size in the crop at the best-scoring cell (no window or penalty: the target is at the crop
centre). A network that measures gives ratios near 0 for all
``j``; one that follows the crop gives a slope (ratio against ``j``) near 0.5 or more.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mtt_runtime.crop import box_to_center, channel_mean, crop, crop_sides
from mtt_runtime.errors import InputError
from mtt_runtime.heads import SIZE_EPS, decode_heads

from .model import MTTrack, tracking_constants
from .train_data import SequencePool, TrainConfig, _pick_frames, template_crop


@dataclass(frozen=True)
class ScaleRow:
    jitter: float  # log scale error of every search crop's side
    log_width: float  # median log(predicted / true width), crop pixels
    log_height: float


def _windows(pool: SequencePool, count: int, length: int, max_gap: int,
             rng: np.random.Generator) -> list[tuple]:
    picked: list[tuple] = []
    for _ in range(100 * count):
        clip = pool.clips[int(rng.integers(len(pool.clips)))]
        frames = _pick_frames(clip, length, max_gap, rng)
        if frames is not None:
            picked.append((clip, *frames))
            if len(picked) == count:
                return picked
    raise InputError(f"found only {len(picked)} of {count} windows that show the target")


# Where the windows come from: generated training-mix sequences, real-imagery training sequences
# (make data's train split), or those with a large target in a small frame.
WINDOW_SOURCES: dict[str, dict[str, float]] = {
    "generated": {},
    "real": {"real_share": 1.0},
    "large": {"real_share": 1.0, "large_target_share": 1.0},
}


@torch.no_grad()
def scale_response(model: MTTrack, jitters: Sequence[float] = (-0.4, -0.2, 0.0, 0.2, 0.4),
                   samples: int = 48, seed: int = 99, mix: str = "uav",
                   windows: str = "generated") -> list[ScaleRow]:
    """One row per scale error, over ``samples`` windows of training sequences of the
    ``windows`` source (training seeds and the train split: this is a property of the network,
    not a benchmark)."""
    if samples < 1:
        raise InputError("samples must be at least 1")
    if windows not in WINDOW_SOURCES:
        raise InputError(f"unknown window source {windows!r} (one of {', '.join(WINDOW_SOURCES)})")
    was_training = model.training
    model.eval()  # batch norm on its running statistics, as in tracking
    try:
        return _rows(model, jitters, samples, seed, mix, windows)
    finally:
        model.train(was_training)


def _rows(model: MTTrack, jitters: Sequence[float], samples: int, seed: int,
          mix: str, windows: str) -> list[ScaleRow]:
    c = tracking_constants(model)
    cfg = TrainConfig(mix=mix, seed=seed, pool=min(32, samples),  # only its sequences
                      **WINDOW_SOURCES[windows])
    rng = np.random.default_rng(seed)
    length = cfg.previous_frames + 1
    picked = _windows(SequencePool(cfg, rng), samples, length, cfg.max_gap, rng)
    template = torch.from_numpy(np.stack([template_crop(clip, t_idx, c)
                                          for clip, _, t_idx in picked]))
    rows = []
    for jitter in jitters:
        searches, true_sizes = [], []
        for clip, current, _ in picked:
            seq = []
            for idx in range(current - length + 1, current + 1):
                cx, cy, w, h = box_to_center(tuple(clip.boxes[idx]))
                _, s_x, _ = crop_sides(w, h, c)
                s_x *= float(np.exp(jitter))
                frame = clip.frames[idx]
                seq.append(crop(frame, (cx, cy), s_x, c.search_size, channel_mean(frame)))
            searches.append(np.stack(seq))
            # The heads answer for the current (last) frame: its target's size in its crop.
            _, _, w, h = box_to_center(tuple(clip.boxes[current]))
            _, s_x, _ = crop_sides(w, h, c)
            scale = c.search_size / (s_x * float(np.exp(jitter)))
            true_sizes.append((w * scale, h * scale))
        heads = model.forward_clip(template, torch.from_numpy(np.stack(searches)))
        # The runtime's own decoding, so the sizes are the ones a tracker would read.
        score, boxes = decode_heads(*(t.numpy() for t in heads), c)
        ratios = []
        for i, (tw, th) in enumerate(true_sizes):
            row, col = np.unravel_index(score[i].argmax(), score[i].shape)
            w, h = np.maximum(boxes[i, 2:, row, col], SIZE_EPS)
            ratios.append((np.log(w / tw), np.log(h / th)))
        r = np.array(ratios)
        rows.append(ScaleRow(float(jitter), float(np.median(r[:, 0])), float(np.median(r[:, 1]))))
    return rows


def slope(rows: Sequence[ScaleRow]) -> float:
    """Least-squares slope of the mean log size ratio against the scale error."""
    if len(rows) < 2:
        raise InputError("a slope needs at least two scale errors")
    j = np.array([r.jitter for r in rows])
    y = np.array([(r.log_width + r.log_height) / 2 for r in rows])
    return float(np.polyfit(j, y, 1)[0])
