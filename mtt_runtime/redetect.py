"""Where a lost target is searched for: search crops laid over the whole frame.

A lost target may come back anywhere (it left the view, the camera cut away). Each frame
while it is lost, ``search_tiles`` search crops at the target's last scale (the template's,
so the network sees it as it learnt it) run through the per-frame graphs as one batch with
the other targets: the crop about the lost target's box (which follows the network's
answer there, so a target given up in view stays boxed), the one at the last candidate (or
the last place the target was held), then those where the aids match the target's first
appearance best over the whole frame (``search_proposals`` of them, ``Aid.proposals``), then
the next ones of a grid that covers the frame, nearest to that place first. One crop's head
reaches about +-80 crop pixels, so the grid's step is ``TILE_OVERLAP`` of that reach in
frame pixels; a frame-wide sweep takes a few frames for a small target, one for a large one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .constants import TrackingConstants

__all__ = ["TILE_OVERLAP", "search_centres", "tile_grid"]

# Neighbouring crops share a fifth of their head's reach, so a target between two is whole in
# one of them.
TILE_OVERLAP = 0.8


def tile_grid(frame_wh: tuple[int, int], s_x: float, c: TrackingConstants,
              origin: np.ndarray) -> np.ndarray:
    """(K, 2) crop centres in frame pixels covering a frame of ``frame_wh`` for crops of
    ``s_x`` frame pixels, nearest to ``origin`` first (ties in row-major order)."""
    reach = (c.score_size - 1) * c.head_stride * s_x / c.search_size
    step = max(TILE_OVERLAP * reach, 1.0)
    axes = []
    for extent in frame_wh:
        count = max(1, math.ceil(extent / step))
        # Centred on the frame, so the edges are covered alike.
        axes.append((np.arange(count) - (count - 1) / 2.0) * step + (extent - 1) / 2.0)
    xs, ys = np.meshgrid(axes[0], axes[1])
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
    order = np.argsort(np.hypot(*(grid - origin).T), kind="stable")
    return grid[order]


def search_centres(grid: np.ndarray, leading: Sequence[np.ndarray], count: int, sweep: int
                   ) -> tuple[np.ndarray, int]:
    """(centres of this frame's crops, the next sweep position): the ``leading`` centres (the
    lost box, the last candidate or the last place held, then the aids' proposals), then crops
    of ``grid`` from position ``sweep`` on, wrapping round, up to ``count`` in all."""
    centres = [np.asarray(c, np.float64) for c in leading[:max(count, 1)]]
    rest = max(0, min(count - len(centres), len(grid)))
    picks = [(sweep + k) % len(grid) for k in range(rest)]
    return (np.concatenate([np.stack(centres), grid[picks]], axis=0),
            (sweep + rest) % len(grid))
