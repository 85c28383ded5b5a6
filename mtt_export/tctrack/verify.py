"""Proof that a TCTrack export computes what the PyTorch model computes, and that the runtime
tracks it as TCTrack's own tracker does.

The measure and tolerance are ``mtt_export.verify``'s: for each graph output, the largest
absolute difference relative to the output's largest magnitude, at most ``TOLERANCE``, on random
inputs (N = 1 and 2) and at every step of a track along a generated clip, both engines fed the
same inputs at every step.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mtt_runtime.engines.onnx_engine import OnnxEngine
from mtt_runtime.tracker import Tracker

from ..verify import (
    GraphDiffs,
    box_corner_difference,
    check_diffs,
    compare_along_clip,
    compare_random,
    weights_named,
)
from .model import TCTrack
from .reference import Box, ReferenceTCTrack, torch_engine


def verify_tctrack_export(model: TCTrack, model_dir: Path, frames: Sequence[np.ndarray],
                          box: Box) -> GraphDiffs:
    """Random inputs (N = 1 and 2) and a clip; raises ValueError naming the worst output
    (``NotFiniteError`` where PyTorch's own output is not finite)."""
    with torch.no_grad(), weights_named(model):
        engine = OnnxEngine(model_dir)
        reference = torch_engine(model, engine.constants)
        diffs = compare_random(reference, engine, n=1)
        diffs.merge(compare_random(reference, engine, n=2, seed=1))
        diffs.merge(compare_along_clip(reference, engine, frames, box))
    return check_diffs(diffs)


def compare_trackers(model: TCTrack, model_dir: str | Path, frames: Sequence[np.ndarray],
                     box: Box) -> dict:
    """TCTrack's own tracker on the PyTorch model and the runtime's ``Tracker`` on the export,
    each on its own state: the largest box-corner difference (pixels) and score difference."""
    runtime = Tracker(model_dir)
    with torch.no_grad():
        reference = ReferenceTCTrack(torch_engine(model, runtime.constants), runtime.constants)
        reference.init(frames[0], box)
        runtime.init(frames[0], box)
        worst_box = worst_score = 0.0
        for frame in frames[1:]:
            a, b = reference.track(frame), runtime.update(frame)
            worst_box = max(worst_box, box_corner_difference(a.box, b.box))
            worst_score = max(worst_score, abs(a.score - b.confidence))
    return {"frames": len(frames), "max_box_diff_px": worst_box, "max_score_diff": worst_score}
