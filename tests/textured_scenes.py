"""Frames made of blurred noise with a textured target pasted at an exact sub-pixel centre: the
correlation filter's and the target flow's tests both need one."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

# The frames' size and the target's, in pixels.
FRAME_WH = (320, 240)
SIZE = np.array([40.0, 30.0])


def texture(seed: int, wh: tuple[int, int], blur: int = 5) -> np.ndarray:
    """(h, w, 3) uint8 noise blurred by a ``blur`` x ``blur`` Gaussian."""
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (wh[1], wh[0], 3), dtype=np.uint8),
                            (blur, blur), 0)


def paste(frame: np.ndarray, seed: int, center: Sequence[float], size: Sequence[float]) -> None:
    """A 64x48 texture stretched to ``size`` with its centre exactly at ``center``, in place."""
    stretched = texture(seed, (64, 48))
    wh = (frame.shape[1], frame.shape[0])
    # Texture pixel (u, v) lies at frame x = center + (u - 31.5) * w / 64.
    kx, ky = size[0] / 64.0, size[1] / 48.0
    warp = np.array([[kx, 0.0, center[0] - 31.5 * kx], [0.0, ky, center[1] - 23.5 * ky]])
    pasted = cv2.warpAffine(stretched, warp, wh, flags=cv2.INTER_LINEAR)
    inside = cv2.warpAffine(np.full((48, 64), 255, np.uint8), warp, wh,
                            flags=cv2.INTER_LINEAR) > 127
    frame[inside] = pasted[inside]


def box_around(center: Sequence[float], size: Sequence[float]
               ) -> tuple[float, float, float, float]:
    """The (x, y, w, h) box whose centre, in the init convention, is ``center``."""
    return (center[0] - (size[0] - 1) / 2, center[1] - (size[1] - 1) / 2, size[0], size[1])
