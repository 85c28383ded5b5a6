"""The frames ``mtt-export`` calibrates its int8 graphs on when no ``--calibrate DATA`` is given.

Frames it can always make: generated clips (``mtt_runtime.synthetic``, on training seeds, so no
evaluation suite's frames are calibrated on), and, where ``make data`` has fetched it, the train
split of the real imagery (consecutive frames of its videos and some of its photographs). Real
frames matter: generated ground is smoother than photographs, and ranges calibrated on it alone
clip real footage. ``CalibrationSet.record`` says which frames they were, for the manifest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mtt_runtime.errors import InputError
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

from .quantize import SEGMENT
from .train_data import TRAIN_SEEDS

# Conditions of the generated clips: plain, a distractor with a size change, darkening with
# camera shake, and motion blur on a low-resolution sensor (what uav* suites hold).
GENERATED_CLIPS: tuple[dict[str, Any], ...] = (
    {},
    {"distractor": True, "scale_change": 0.3},
    {"illumination_change": 0.5, "camera_jitter": 2.0},
    {"motion_blur": 6.0, "downscale": 2, "motion": "fast"},
)
FRAMES_PER_CLIP = 2 * SEGMENT  # consecutive frames: the tracker restarts every SEGMENT
VIDEO_FRAMES = 2 * SEGMENT  # per video of the train split
PHOTOS = 4 * SEGMENT  # photographs of the train split, each shown as one frame
FRAME_SIZE = (640, 360)  # photographs are cut to this, the size of the generated clips


@dataclass
class CalibrationSet:
    frames: list[np.ndarray] = field(default_factory=list)
    record: dict[str, Any] = field(default_factory=dict)


def generated_frames(into: CalibrationSet) -> None:
    """FRAMES_PER_CLIP frames of each of GENERATED_CLIPS, on the last training seeds."""
    clips = []
    for i, changes in enumerate(GENERATED_CLIPS):
        seed = TRAIN_SEEDS[-1 - i]
        spec = ClipSpec(frames=FRAMES_PER_CLIP, seed=seed, **changes)
        into.frames += list(generate_clip(spec).frames)
        clips.append({"seed": seed, "frames": FRAMES_PER_CLIP, "spec": changes})
    into.record["generated"] = clips


def _cover(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` cut to the aspect of ``size`` about its centre and resized to it."""
    width, height = size
    h, w = image.shape[:2]
    scale = max(width / w, height / h)
    cw, ch = round(width / scale), round(height / scale)
    x, y = (w - cw) // 2, (h - ch) // 2
    return cv2.resize(np.ascontiguousarray(image[y:y + ch, x:x + cw, :3]), size,
                      interpolation=cv2.INTER_AREA)


def real_frames(into: CalibrationSet, data_dir: Path | None = None) -> None:
    """Frames of ``make data``'s train split (``data_dir``: default ``$MTT_HOME/data``); where
    it is missing the record says so and no frame is added."""
    from mtt_runtime.realdata.library import open_library
    from mtt_runtime.realdata.split import TRAIN

    try:
        library = open_library(data_dir, TRAIN)
    except InputError as exc:
        into.record["real"] = {"files": [], "missing": str(exc)}
        return
    files = []
    for entry in library.videos:
        frames = library.video_frames(entry, 0, VIDEO_FRAMES)
        into.frames += [_cover(f, FRAME_SIZE) for f in frames]
        files.append({"file": entry.file, "sha256": entry.sha256,
                      "frames": f"0-{VIDEO_FRAMES - 1}"})
    images = library.images
    if images:
        picks = sorted({int(i) for i in np.linspace(0, len(images) - 1, min(PHOTOS, len(images)))})
        # Whole segments only: each segment's frames share one size and one track.
        picks = picks[:len(picks) - len(picks) % SEGMENT]
        for i in picks:
            into.frames.append(_cover(library.photo(images[i]), FRAME_SIZE))
            files.append({"file": images[i].file, "sha256": images[i].sha256, "frames": "photo"})
    into.record["real"] = {"split": TRAIN, "data_dir": str(library.data_dir), "files": files}


def default_calibration(data_dir: Path | None = None) -> CalibrationSet:
    """The generated frames, then those of the real train split where present."""
    found = CalibrationSet()
    generated_frames(found)
    real_frames(found, data_dir)
    found.record["frames"] = len(found.frames)
    found.record["frame_size"] = list(FRAME_SIZE)
    return found
