"""pysot's crop (``SiameseTracker.get_subwindow``): the ``"subwindow"`` crop of the tracking rules.

An integer window of ``side`` frame pixels whose first pixel is ``floor(c - (side + 1) / 2 + 0.5)``
per axis; pixels outside the frame take the fill value as a uint8 image holds it (truncated);
the window is resized to the crop size with ``cv2.resize`` (bilinear) on the uint8 pixels, so the
crop is quantised as pysot's is. pysot pads the whole frame before slicing; this builds only the
window, which gives the same pixels. The side itself is ``round(s)`` of the wanted side
(:func:`subwindow_side`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def subwindow_side(side: float) -> int:
    """Whole-pixel side of a wanted side ``side``: Python's ``round`` (half to even), as pysot."""
    if not (math.isfinite(side) and side > 0.0):
        raise ValueError(f"bad crop side {side}")
    return max(1, int(round(float(side))))


def subwindow_origin(center: float, side: int) -> int:
    """First frame pixel of the window along one axis."""
    return math.floor(center - (side + 1) / 2 + 0.5)


def crop_subwindow_into(
    frame: np.ndarray,
    center_xy: tuple[float, float],
    side: int,
    out_size: int,
    fill: np.ndarray | tuple[float, float, float],
    out: np.ndarray,
) -> np.ndarray:
    """Write the crop into ``out`` ((3, out_size, out_size) float32, BGR 0..255); returns it.

    ``frame`` is HxWx3 uint8 (pysot's images); ``fill`` is the channel mean the padding takes.
    """
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 frame, got {frame.dtype} {frame.shape}")
    if out.shape != (3, out_size, out_size) or out.dtype != np.float32:
        raise ValueError(
            f"out must be float32 (3, {out_size}, {out_size}), got {out.dtype} {out.shape}"
        )
    cx, cy = float(center_xy[0]), float(center_xy[1])
    if not (math.isfinite(cx) and math.isfinite(cy)) or side < 1:
        raise ValueError(f"bad crop centre {center_xy} or side {side}")
    rows, cols = frame.shape[:2]
    x0, y0 = subwindow_origin(cx, side), subwindow_origin(cy, side)
    # The part of the window inside the frame, in frame and in window coordinates.
    fx0, fy0 = max(x0, 0), max(y0, 0)
    fx1, fy1 = min(x0 + side, cols), min(y0 + side, rows)
    if fx0 == x0 and fy0 == y0 and fx1 == x0 + side and fy1 == y0 + side:
        patch = frame[y0:y0 + side, x0:x0 + side]
    else:
        # A float mean assigned into uint8 truncates, as in pysot's padded image.
        patch = np.empty((side, side, 3), np.uint8)
        patch[...] = np.asarray(fill, dtype=np.float64).reshape(3)
        if fx0 < fx1 and fy0 < fy1:
            patch[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0] = frame[fy0:fy1, fx0:fx1]
    if side != out_size:
        patch = cv2.resize(patch, (out_size, out_size))
    np.copyto(out, patch.transpose(2, 0, 1))
    return out
