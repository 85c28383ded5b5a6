"""The background's motion from one frame to the next, which the camera's zoom and the target's
flow read (measured once per frame for all of them, by ``chain.AidChain``).

The motion is a similarity transform fitted (RANSAC) to points of a regular grid tracked by
pyramidal Lucas-Kanade flow from the previous frame, with every target's region left out, on
frames downscaled to ``ZOOM_SIDE``; its scale is the camera's zoom. The flow itself drops
points on flat ground (its minimum-eigenvalue test), so no corner detector runs. Where too few
points agree (a flat or dark frame, a cut), or the fit zooms beyond ``MAX_ZOOM_STEP``, there is
no motion (and a zoom of 1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .base import AidState

__all__ = ["MAX_ZOOM_STEP", "ZOOM_SIDE", "ZoomFrame", "background_motion", "frame_zoom",
           "grey_uint8", "zoom_frame", "zoom_of"]

# Frames are measured at most this many pixels on their longer side: the flow's cost stays a
# few milliseconds whatever the video, and a zoom shows in the whole image's geometry anyway.
ZOOM_SIDE = 320
# Fewer agreeing points than this is no measurement (RANSAC on a handful fits noise).
MIN_POINTS = 20
# The grid's spacing in measured pixels: 144 points on a 320 x 180 frame. A corner detector
# placed its points a little better but took as long as the flow (1.2 ms on a 2-core EPYC).
GRID_STEP = 20
# Where fewer than twice MIN_POINTS lie outside the targets (a small frame, a target that fills
# most of it), the spacing halves, down to this.
MIN_GRID_STEP = 5
# A zoom of more than a quarter between two frames is a cut or a failed fit, not a camera.
MAX_ZOOM_STEP = 1.25
# Each target's region, this many times its size, is left out: the target's own growth or
# motion must not count as the camera's.
TARGET_MARGIN = 1.5
# Corners whose flow disagrees with the fit by more than this (measured pixels) are outliers.
RANSAC_THRESHOLD = 1.0


@dataclass(frozen=True, eq=False)
class ZoomFrame(AidState):
    """What the next frame's background motion is measured against: the frame in grey,
    downscaled by ``factor`` (at most 1) so that its longer side is at most ``ZOOM_SIDE``. One
    object is shared by the targets of a frame."""

    gray: np.ndarray  # (h, w) uint8
    factor: float

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> ZoomFrame:
        factor = arrays.get("factor")
        if factor is not None and (factor.shape != () or factor.dtype not in (np.float32,
                                                                             np.float64)):
            raise ValueError(f"factor {factor!r} is not in (0, 1]")
        state = super().from_arrays({k: (float(v) if k == "factor" else v)
                                     for k, v in arrays.items()})
        return state  # type: ignore[return-value]

    def check(self) -> None:
        gray = self.gray
        if (gray.dtype != np.uint8 or gray.ndim != 2 or 0 in gray.shape
                or max(gray.shape) > ZOOM_SIDE):
            raise ValueError(f"gray {gray.dtype} {gray.shape} is not a grey image of at most "
                             f"{ZOOM_SIDE} pixels a side")
        if not 0.0 < float(self.factor) <= 1.0:
            raise ValueError(f"factor {self.factor!r} is not in (0, 1]")


def zoom_frame(frame: np.ndarray, gray: np.ndarray | None = None) -> ZoomFrame:
    """The :class:`ZoomFrame` of an HxWx3 BGR frame (uint8, or float in 0..255); ``gray`` is
    the frame in grey where already converted."""
    h, w = frame.shape[:2]
    factor = min(1.0, ZOOM_SIDE / max(h, w))
    gray = grey_uint8(frame) if gray is None else gray
    if factor < 1.0:
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return ZoomFrame(gray=gray, factor=factor)


def grey_uint8(image: np.ndarray) -> np.ndarray:
    """An HxWx3 BGR image (uint8, or float in 0..255; a view is fine) in grey, uint8."""
    pixels = image if image.dtype == np.uint8 else np.clip(image, 0, 255).astype(np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_BGR2GRAY)


def frame_zoom(previous: ZoomFrame, current: ZoomFrame,
               targets: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    """The scale from ``previous`` to ``current`` of the background, outside every target's
    region (``targets``: (centre, size) pairs in frame pixels of ``previous``); 1.0 where it
    cannot be measured."""
    return zoom_of(background_motion(previous, current, targets))


def zoom_of(motion: np.ndarray | None) -> float:
    """The scale of a :func:`background_motion` fit; 1.0 for no fit."""
    return 1.0 if motion is None else math.hypot(float(motion[0, 0]), float(motion[1, 0]))


def background_motion(previous: ZoomFrame, current: ZoomFrame,
                      targets: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """The similarity transform (2x3, frame pixels to frame pixels) that carries the background
    of ``previous`` onto ``current``, fitted outside every target's region; None where too few
    points agree or the fit zooms beyond ``MAX_ZOOM_STEP``."""
    if previous.gray.shape != current.gray.shape or previous.factor != current.factor:
        return None  # another video's frame, or a resized one: nothing to compare
    f = previous.factor
    mask = np.full(previous.gray.shape, 255, dtype=np.uint8)
    for center, size in targets:
        half_w, half_h = (TARGET_MARGIN * f / 2.0) * np.asarray(size, dtype=np.float64)
        cx, cy = f * np.asarray(center, dtype=np.float64)
        x0, y0 = max(0, math.floor(cx - half_w)), max(0, math.floor(cy - half_h))
        mask[y0:max(y0, math.ceil(cy + half_h) + 1), x0:max(x0, math.ceil(cx + half_w) + 1)] = 0
    points = _grid_points(mask)
    if len(points) < MIN_POINTS:
        return None
    moved, found, _ = cv2.calcOpticalFlowPyrLK(previous.gray, current.gray, points, None,
                                               winSize=(15, 15), maxLevel=3)
    found = found.ravel() == 1
    if found.sum() < MIN_POINTS:
        return None
    fit, inliers = cv2.estimateAffinePartial2D(points[found], moved[found], method=cv2.RANSAC,
                                               ransacReprojThreshold=RANSAC_THRESHOLD)
    if fit is None or inliers is None or int(inliers.sum()) < MIN_POINTS:
        return None
    # A zoom of more than MAX_ZOOM_STEP is a cut or a failed fit: no motion at all.
    zoom = math.hypot(float(fit[0, 0]), float(fit[1, 0]))
    if not (math.isfinite(zoom) and 1.0 / MAX_ZOOM_STEP < zoom < MAX_ZOOM_STEP):
        return None
    # Measured on the downscaled frames; the scale and rotation carry over, the shift scales.
    motion = fit.astype(np.float64)
    motion[:, 2] /= f
    return motion


def _grid_points(mask: np.ndarray) -> np.ndarray:
    """A grid's points (N, 1, 2) float32 where ``mask`` is set, half a step in from the top-left
    edges: ``GRID_STEP`` apart, or closer (halved down to ``MIN_GRID_STEP``) until at least
    twice ``MIN_POINTS`` of them are set."""
    h, w = mask.shape
    step = GRID_STEP
    while True:
        ys, xs = np.mgrid[step // 2:h:step, step // 2:w:step]
        keep = mask[ys, xs] > 0
        if keep.sum() >= 2 * MIN_POINTS or step // 2 < MIN_GRID_STEP:
            return np.stack([xs[keep], ys[keep]], axis=1).astype(np.float32).reshape(-1, 1, 2)
        step //= 2
