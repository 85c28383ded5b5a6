"""Whether a target's snapshot, restored into a new tracker, tracks on exactly as the original."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mtt_runtime.tracker import TargetState, Tracker


def replayed_boxes(model_dir: Path, constants: Mapping[str, float], frames: Sequence[np.ndarray],
                   box: tuple[float, float, float, float], saved_after: int = 2
                   ) -> tuple[list[tuple[float, ...]], list[tuple[float, ...]]]:
    """(boxes tracked straight on, boxes of the restored snapshot) over the frames after
    ``frames[saved_after]``, the snapshot taken there."""
    tracker = Tracker(model_dir, constants=dict(constants))
    tracker.init(frames[0], box)
    for frame in frames[1:saved_after + 1]:
        tracker.update(frame)
    saved = tracker.states[0].to_bytes()
    rest = frames[saved_after + 1:]
    straight = [tracker.update(f).box for f in rest]
    restored = Tracker(model_dir, constants=dict(constants))
    restored.states = [TargetState.from_bytes(saved)]
    return straight, [restored.update(f).box for f in rest]


def check_snapshot_continues(model_dir: Path, constants: Mapping[str, float],
                             frames: Sequence[np.ndarray],
                             box: tuple[float, float, float, float]) -> None:
    """Assert that a snapshot under ``constants`` tracks on exactly as the original, and that
    those constants moved the boxes (so the state they add was exercised)."""
    straight, restored = replayed_boxes(model_dir, constants, frames, box)
    assert restored == straight
    plain, _ = replayed_boxes(model_dir, {}, frames, box)
    assert plain != straight
