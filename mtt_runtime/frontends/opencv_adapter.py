"""MT-Track behind OpenCV's tracker interface, for apps written against ``cv2.Tracker``.

    tracker = create_tracker("model/")          # like cv2.TrackerMIL_create()
    tracker.init(frame, (x, y, w, h))
    ok, (x, y, w, h) = tracker.update(frame)    # integer box, as cv2 trackers return
    tracker.last_result.confidence              # what cv2's interface has no room for

``ok`` rule: False while the model's presence rule says the target is lost (a model exported
with ``--constant presence=1``, as ``--preset demo-lt`` is: ``last_result.present``), and for a
box that does not lie at least partly inside the frame or is not finite; True otherwise. Without
the presence rule MT-Track always predicts a box, so ``ok`` is then False only for a box that
no longer overlaps the frame at all, and is not a loss detector.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.tracker import Tracker, TrackResult

IntBox = tuple[int, int, int, int]


def box_ok(box: Sequence[float], frame_shape: Sequence[int]) -> bool:
    """The ``ok`` rule: finite, positive size, and overlapping a frame of shape (H, W[, C])."""
    x, y, w, h = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        return False
    height, width = int(frame_shape[0]), int(frame_shape[1])
    return x < width and y < height and x + w > 0 and y + h > 0


def to_int_box(box: Sequence[float]) -> IntBox:
    """Round each of x, y, w, h to the nearest integer (half to even, as cvRound does).

    A non-finite value becomes 0 so the result is always a valid cv2 Rect; ``ok`` is False then.
    """
    return tuple(round(v) if math.isfinite(v) else 0 for v in (float(b) for b in box))  # type: ignore[return-value]


def _as_bgr(frame: np.ndarray) -> np.ndarray:
    # cv2 trackers accept grayscale and BGRA frames too; the network wants 3-channel BGR.
    frame = np.asarray(frame)
    if frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] == 1):
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    return frame


class CvTracker:
    """OpenCV-style single-target tracker: ``init(frame, bbox)``, ``update(frame)``.

    ``model``: a model folder (then ``tracker_kwargs`` go to :class:`Tracker`: ``tau``,
    ``threads``, ``providers``, ``optimization``, ``precision``: fp32 by default, ``"auto"``
    for the fastest variant this CPU runs natively and the folder holds) or a ready
    :class:`Tracker`, which is shared, not copied (its stateful API is used, so give each
    CvTracker its own Tracker).
    """

    def __init__(self, model: str | os.PathLike[str] | Tracker, **tracker_kwargs: Any) -> None:
        if isinstance(model, Tracker):
            if tracker_kwargs:
                raise TypeError("tracker options apply to a model folder, not a ready Tracker")
            self.tracker = model
        else:
            self.tracker = Tracker(os.fspath(model), **tracker_kwargs)
        self.last_result: TrackResult | None = None
        self._initialised = False

    def init(self, frame: np.ndarray, bbox: Sequence[float]) -> None:
        """Start tracking ``bbox`` (x, y, w, h; ints or floats) in ``frame``.

        Raises ValueError for a box with non-positive or non-finite size or entirely outside
        the frame (cv2 would raise cv2.error; there is nothing sensible to track).
        """
        image = _as_bgr(frame)
        if len(bbox) != 4:
            raise ValueError(f"bbox must be (x, y, w, h), got {bbox!r}")
        box = tuple(float(v) for v in bbox)
        if not box_ok(box, image.shape):
            raise ValueError(
                f"bbox {bbox!r} needs a finite, positive size and must overlap the "
                f"{image.shape[1]}x{image.shape[0]} frame"
            )
        self.tracker.init(image, box)  # type: ignore[arg-type]
        self.last_result = None
        self._initialised = True

    def update(self, frame: np.ndarray) -> tuple[bool, IntBox]:
        """Track one frame: ``(ok, (x, y, w, h))`` with the box rounded to integers; ``ok`` is
        False while the target is lost (the box is then where its search follows it)."""
        if not self._initialised:
            raise RuntimeError("call init(frame, bbox) before update(frame)")
        image = _as_bgr(frame)
        result = self.tracker.update(image)
        self.last_result = result
        return result.present and box_ok(result.box, image.shape), to_int_box(result.box)


def create_tracker(
    model_dir: str | os.PathLike[str] | None = None, **tracker_kwargs: Any
) -> CvTracker:
    """A :class:`CvTracker` in the style of ``cv2.TrackerMIL_create()``.

    ``model_dir`` defaults to ``$MTT_MODEL``, then the model ``make demo`` builds (ModelError,
    one line, when there is none); ``precision="auto"`` runs the fastest variant here
    (``Tracker``).
    """
    return CvTracker(resolve_model_dir(model_dir), **tracker_kwargs)
