"""Still-image pairs for training: one photograph seen twice, the second time moved.

The template frame shows a region of the photograph with a textured box in it (the object);
the search frame shows the same photograph under a random similarity transform of the template
frame (scale, rotation, shift) and a photometric change (contrast, brightness, gamma, colour
balance, blur, noise). ``search_corners`` are the template box's corners mapped through that
transform and ``search_box`` their axis-aligned bounding box: both exact, since both frames are
resampled from the photograph through known maps, and the box is where the map sends it.

Coordinates are continuous pixel coordinates (pixel i spans [i, i+1)), as the ground truth of
every clip in this project.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mtt_runtime.synthetic.clips import Clip, ClipSpec

from .compose import textured_box

# Object side in the template frame (px, log-uniform), as a share of the frame's short side.
OBJECT_SIDE = (16.0, 0.35)
# The object's side as a share of the photograph's short side (where it is cut).
OBJECT_SHARE = (0.05, 0.25)
SCALE_RANGE = (0.7, 1.4)
MAX_ROTATION_DEG = 15.0


@dataclass(eq=False)
class StillPair:
    """Template and search frames (HxWx3 uint8 BGR) of one photograph, with the object's box
    in each (x, y, w, h); ``transform`` (2x3) maps template-frame points to search-frame
    points; ``source`` is the data file (or '' for a photograph passed in)."""

    template: np.ndarray
    template_box: np.ndarray
    search: np.ndarray
    search_box: np.ndarray
    search_corners: np.ndarray
    transform: np.ndarray
    source: str = ""

    def to_clip(self) -> Clip:
        """The pair as a two-frame Clip (template first), for code that samples clips."""
        height, width = self.template.shape[:2]
        spec = ClipSpec(frames=2, width=width, height=height,
                        target_size=(max(float(self.template_box[2]), 2.0),
                                     max(float(self.template_box[3]), 2.0)))
        boxes = np.stack([self.template_box, self.search_box]).astype(np.float64)
        return Clip(frames=[self.template, self.search], boxes=boxes, attributes=[], spec=spec,
                    drawn_boxes=boxes.copy())


def _homogeneous(matrix: np.ndarray) -> np.ndarray:
    return np.vstack([matrix, [0.0, 0.0, 1.0]])


def _render(photo: np.ndarray, to_frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The frame that ``to_frame`` (3x3, photo -> frame, continuous coordinates) makes."""
    scale = math.sqrt(abs(np.linalg.det(to_frame[:2, :2])))
    source = photo
    if scale < 0.67:  # reduce first so that bilinear sampling does not alias
        factor = scale * 1.5
        size_r = (max(1, round(photo.shape[1] * factor)), max(1, round(photo.shape[0] * factor)))
        source = cv2.resize(photo, size_r, interpolation=cv2.INTER_AREA)
        shrink = np.diag([photo.shape[1] / size_r[0], photo.shape[0] / size_r[1], 1.0])
        to_frame = to_frame @ shrink  # reduced-photo coordinates -> frame
    # OpenCV indexes pixel centres: continuous = index + 0.5 on both sides.
    half = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    unhalf = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    inverse = np.linalg.inv(unhalf @ to_frame @ half)  # frame index -> source index
    # Outside the photograph: its mean colour, as a tracker's crop pads (a mirrored border
    # would show a second copy of the object).
    mean = tuple(float(v) for v in cv2.mean(photo)[:3])
    return cv2.warpAffine(source, inverse[:2], size,
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=mean)


def _photometric(rng: np.random.Generator, frame: np.ndarray) -> np.ndarray:
    """Gamma, colour balance, contrast and brightness (one lookup table per channel), then
    sometimes a defocus blur, then sensor noise."""
    gamma = float(np.exp(rng.uniform(np.log(0.7), np.log(1.4))))
    gains = rng.uniform(0.9, 1.1, size=3)
    contrast = rng.uniform(0.6, 1.3)
    brightness = rng.uniform(-0.12, 0.12)
    levels = (np.arange(256) / 255.0) ** gamma
    table = ((levels[:, None] * gains - 0.5) * contrast + 0.5 + brightness) * 255.0
    table = np.clip(np.rint(table), 0, 255).astype(np.uint8).reshape(256, 1, 3)
    image = cv2.LUT(frame, table)
    if rng.random() < 0.3:
        image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.5, 1.5)))
    noisy = image.astype(np.float32)
    noisy += np.float32(rng.uniform(0, 5)) * rng.standard_normal(image.shape, np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def still_pair_from_photo(
    photo: np.ndarray,
    rng: np.random.Generator,
    size: tuple[int, int] = (640, 360),
    object_box: tuple[float, float, float, float] | None = None,
    photometric: bool = True,
    source: str = "",
) -> StillPair:
    """A pair from ``photo`` (uint8 BGR) at frame ``size`` (width, height); ``object_box``
    (photo pixels, x, y, w, h) is the object, else a textured box is chosen."""
    width, height = size
    if object_box is None:
        aspect = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
        box = textured_box(rng, photo, aspect, share=OBJECT_SHARE)
    else:
        box = np.asarray(object_box, np.float64)
    x, y, w, h = (float(v) for v in box)
    centre = np.array([x + w / 2, y + h / 2])

    # Template view: the object at a random size, somewhere well inside the frame.
    side = math.exp(rng.uniform(math.log(OBJECT_SIDE[0]),
                                math.log(max(OBJECT_SIDE[1] * min(width, height), 17.0))))
    ph, pw = photo.shape[:2]
    # As close as asked, but not so far that the view runs off the photograph, and never so
    # close that the object leaves the frame (that bound wins).
    m = max(side / math.sqrt(w * h), width / pw, height / ph)
    m = min(m, 0.8 * width / w, 0.8 * height / h)
    frame_wh, object_wh = np.array([width, height], float), m * np.array([w, h])
    # Where the object's centre may go in the frame: inside it, with the view on the photo.
    lo = np.maximum(object_wh / 2 + 2, m * centre - (m * np.array([pw, ph]) - frame_wh))
    hi = np.minimum(frame_wh - object_wh / 2 - 2, m * centre)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    at = lo + rng.uniform(size=2) * (hi - lo)
    to_template = np.array([[m, 0.0, at[0] - m * centre[0]], [0.0, m, at[1] - m * centre[1]],
                            [0.0, 0.0, 1.0]])
    template_box = np.array([at[0] - m * w / 2, at[1] - m * h / 2, m * w, m * h])

    # Search view: a similarity of the template frame about the object's centre.
    scale = math.exp(rng.uniform(math.log(SCALE_RANGE[0]), math.log(SCALE_RANGE[1])))
    angle = math.radians(rng.uniform(-MAX_ROTATION_DEG, MAX_ROTATION_DEG))
    rotation = scale * np.array([[math.cos(angle), -math.sin(angle)],
                                 [math.sin(angle), math.cos(angle)]])
    corners = np.array([[template_box[0], template_box[1]],
                        [template_box[0] + template_box[2], template_box[1]],
                        [template_box[0] + template_box[2], template_box[1] + template_box[3]],
                        [template_box[0], template_box[1] + template_box[3]]])
    turned = (corners - at) @ rotation.T
    low, high = turned.min(axis=0), turned.max(axis=0)
    # The mapped box stays inside the search frame: its centre goes where that allows.
    lo = -low + 1.0
    hi = np.array([width, height]) - high - 1.0
    to = np.where(hi > lo, lo + rng.uniform(size=2) * (hi - lo), np.array([width, height]) / 2)
    transform = np.hstack([rotation, (to - rotation @ at)[:, None]])
    search_corners = turned + to
    mins, maxs = search_corners.min(axis=0), search_corners.max(axis=0)
    search_box = np.array([mins[0], mins[1], maxs[0] - mins[0], maxs[1] - mins[1]])

    template = _render(photo, to_template, size)
    search = _render(photo, _homogeneous(transform) @ to_template, size)
    if photometric:
        search = _photometric(rng, search)
    return StillPair(template, template_box, search, search_box, search_corners, transform,
                     source)
