"""The camera's zoom: each target's size scaled by the background's zoom before the crop.

A camera that zooms, or a drone that climbs or sinks over flat ground, scales the whole image;
the network's size answer follows such a change only slowly (``lr``), so under
``camera_zoom: 1`` each target's size is scaled by the background's own change (the scale of
``background.background_motion``) before the frame is tracked. Where there is no motion (a
flat or dark frame, a cut, a target without the last frame) the target keeps its size.
"""

from __future__ import annotations

import numpy as np

from .background import zoom_of
from .base import Aid, AidState, AidTarget

__all__ = ["CameraZoom"]


class CameraZoom(Aid):
    """No state of its own: it reads the background's motion the chain measures."""

    name = "camera_zoom"
    uses_motion = True
    moves_box = False

    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> None:
        return None

    def before_crop(self, state: AidState | None, target: AidTarget) -> np.ndarray:
        zoom = zoom_of(target.motion)
        return target.size * zoom if zoom != 1.0 else target.size
