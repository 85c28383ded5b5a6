"""Images shrunk by a power of two, each step the mean of 2 x 2 blocks: the windows the aids
cut about a huge target are worked at a bounded size. OpenCV's area resize to exactly half is
a fast path; to another whole fraction it is ten times slower (17 ms against 1.5 ms for a
2444 x 2160 colour window, shrunk by 4 at once or halved twice, on a 2-core EPYC)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["halving_factor", "halved"]


def halving_factor(width: int, height: int, cap: float) -> int:
    """The least power of two that shrinks a ``width`` x ``height`` image to at most ``cap`` on
    its longer side, but never past one pixel on its shorter side (1 where it fits)."""
    factor = 1
    while max(width, height) / factor > cap and min(width, height) >= 2 * factor:
        factor *= 2
    return factor


def halved(image: np.ndarray, factor: int) -> np.ndarray:
    """``image`` shrunk by ``factor`` (a power of two no larger than its sides): its rows and
    columns past the last whole block left out, then halved step by step."""
    h, w = image.shape[:2]
    out = image[:h - h % factor, :w - w % factor]
    while factor > 1:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2),
                         interpolation=cv2.INTER_AREA)
        factor //= 2
    return out
