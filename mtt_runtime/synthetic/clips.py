"""Seeded generator of small UAV-like test clips with exact ground truth.

One generator serves the tests, the demo, the benchmarks and training, so it is deterministic:
the same :class:`ClipSpec` gives bit-identical frames and boxes on every run and machine (numpy's
seeded generators and cv2's deterministic resampling only). Each ingredient (background, target,
target path, camera, distractor, occluder) draws from its own random stream spawned from the seed,
so switching the distractor or the occluder on or off leaves everything else unchanged.

Scene: a textured aerial-looking ground (colour noise at several scales, roads, blobs) seen by a
camera that can pan and shake; a saturated, bordered target patch moving on a smooth random path
(a sum of sines) with an optional smooth size change; optionally a similar-looking distractor, a
partial occluder and an illumination ramp; and the harder UAV conditions of the benchmark suite:
aspect-ratio change, an opaque cover that hides the target completely for a while, an excursion
that takes the target out of the view and back, motion blur along the target's motion and a
low-resolution sensor (frames reduced and enlarged again). Ground truth is the target's true
rectangle as drawn: the patch is resampled onto the sub-pixel box [x, x+w) x [y, y+h) (pixel i
spans [i, i+1)), so pixels fully inside the box are pure target and pixels fully outside are
untouched.

Ground truth where the target cannot be seen follows UAV123: a NaN row when the target is fully
hidden by the cover or fully outside the frame (``Clip.boxes``; the scores skip those frames).
While the target is partly outside the frame its box is clipped to the frame (an annotator marks
what is visible). While it is partly covered (``occlusion``, or the cover arriving and leaving),
the box stays the full rectangle, as UAV123 annotates occluded targets. ``Clip.drawn_boxes``
always holds the full rectangles.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mtt_runtime.atomic_output import StagedFile
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.video import IMAGE_EXTENSIONS, count_video_frames, open_writer

MOTIONS: tuple[str, ...] = ("static", "smooth", "fast")

# Attribute names follow the UAV123 / paper challenge list.
SCALE_VARIATION = "Scale Variation"
FAST_MOTION = "Fast Motion"
SIMILAR_OBJECT = "Similar Object"
CAMERA_MOTION = "Camera Motion"
PARTIAL_OCCLUSION = "Partial Occlusion"
ILLUMINATION_VARIATION = "Illumination Variation"
LOW_RESOLUTION = "Low Resolution"
ASPECT_RATIO_CHANGE = "Aspect Ratio Change"
FULL_OCCLUSION = "Full Occlusion"
OUT_OF_VIEW = "Out-of-View"
MOTION_BLUR = "Motion Blur"
# Not a UAV123 attribute: the view switches to other ground and back (an edited video, a
# camera switched between two views), the target coming back at another place.
CAMERA_CUT = "Camera Cut"

# Thresholds for tagging attributes from the realised ground truth. Fast motion and low
# resolution use UAV123's definitions (centre moves > 20 px between frames; box < 400 px).
# UAV123's scale rule (size ratio outside [0.5, 2]) suits minute-long videos; our clips are
# short, so a size change of 20% already counts.
FAST_MOTION_PX = 20.0
LOW_RESOLUTION_AREA = 400.0
SCALE_VARIATION_RATIO = 1.2
# Aspect ratio: UAV123 tags a ratio change outside [0.5, 2]; the same short-clip reasoning as
# for scale applies.
ASPECT_RATIO_CHANGE_RATIO = 1.2

# Fractions of the clip during which the cover hides the target and the target leaves the view.
# They do not overlap, so a sequence with both has two separate absences to recover from.
_COVER_WINDOW = (0.12, 0.42)
_EXIT_WINDOW = (0.5, 0.85)

# The kinds of a planned absence (:class:`Absence`).
LEAVES_VIEW, HIDDEN, CUT_AWAY = "out-of-view", "full-occlusion", "camera-cut"
ABSENCE_KINDS: tuple[str, ...] = (LEAVES_VIEW, HIDDEN, CUT_AWAY)
# Frames an exit takes to leave the view (and to come back), and a cover to slide over the
# target (and off it), before and after the frames it is away; every absence keeps this many
# frames clear before and after it, of the clip's ends and of the other absences.
EXIT_RAMP = 20
COVER_SLIDE = 12
ABSENCE_LEAD = max(EXIT_RAMP, COVER_SLIDE)
# How far (px) the view of the first ground is shifted when a cut comes back to it.
_CUT_SHIFT = (40.0, 120.0)
# A cut brings the target back at least this share of the frame's diagonal from where it was.
_CUT_JUMP_SHARE = 0.25

# Periods (frames) of the sine components of the target's path. Smooth: slow drifts, a few px
# per frame on a 640x360 clip. Fast: adds short periods, tens of px per frame.
_SMOOTH_PERIODS = (120.0, 400.0)
_FAST_PERIODS = (16.0, 32.0)

# Base colours of the ground (BGR): grass, soil, asphalt, sand, dry field.
_TERRAIN_BGR = ((70, 125, 95), (70, 100, 130), (115, 115, 110), (125, 160, 175), (90, 140, 150))

# New streams go at the end: child i of a SeedSequence depends only on i, so adding one leaves
# every existing stream (and so every clip made without the new ingredient) bit-identical.
_STREAMS = ("background", "target", "path", "camera", "distractor", "occluder", "cover", "exit",
            "absence", "elsewhere")


@dataclass(frozen=True)
class Absence:
    """One planned absence of the target: from frame ``start`` it is away for ``frames``
    frames.

    kind: ``"out-of-view"``: it moves out across the frame edge nearest to it over the
    ``EXIT_RAMP`` frames before ``start`` and back over the ``EXIT_RAMP`` after (the ground
    truth clipped to the frame while it is partly out); ``"full-occlusion"``: an opaque cover
    slides over it in the ``COVER_SLIDE`` frames before, stays over it and slides off it after;
    ``"camera-cut"``: frames start..start+frames-1 show other ground, then the view is back on
    the first ground, shifted, with the target at another place (a new path). The frames the
    ground truth marks absent (NaN) are exactly these for a cut and a cover, and for an exit
    these and the few frames of its ramps in which the target is already wholly out.
    """

    kind: str
    start: int
    frames: int


@dataclass(frozen=True)
class ClipSpec:
    """What to generate. Sizes in pixels; ``target_size`` is (width, height) at frame 0.

    motion: 'static' (only camera shake moves the target), 'smooth' or 'fast'.
    scale_change: total relative size change over the clip (0.3: the last frame's target is
        1.3 times the first's; -0.3: 0.7 times), applied as a smooth ramp.
    distractor: add a similar-looking object (same hue family and size) moving elsewhere.
    camera_jitter: standard deviation in px of per-frame camera shake (moves the whole image).
    camera_pan: total background pan in px over the clip, in a random direction (the camera
        follows the target, so the target's own path is not panned).
    illumination_change: the frame brightness ramps down to (1 - this) of the start.
    occlusion: an object crosses in front of the target around the middle of the clip,
        covering part of it (the ground truth stays the target's full rectangle).
    target_color: draw the target (and distractor) as one solid BGR colour, with no texture or
        border: a test mode in which the drawn rectangle can be checked exactly.
    seed: non-negative integer; everything random derives from it.
    aspect_change: total relative change of the width/height ratio over the clip (0.5: the
        last frame's box is 1.5 times as wide for its height), at constant area, as a ramp.
    full_occlusion: an opaque cover (a roof, a bridge) passes over the target in the first
        half of the clip and hides it completely for some frames (ground truth NaN there).
    out_of_view: in the second half the target leaves the view across a frame edge and comes
        back (ground truth clipped to the frame while partly out, NaN while fully out).
    motion_blur: length in px of a linear blur along the target's image motion, applied to
        every frame but the first (the one a tracker is initialised on).
    downscale: low-resolution sensor: each frame is reduced by this integer factor and
        enlarged back to its size (1: off); fine texture is lost, the boxes still apply.
    absences: the target's planned absences (:class:`Absence`), in time order, each with
        ``ABSENCE_LEAD`` frames clear before and after it; not with ``out_of_view`` or
        ``full_occlusion`` (the short absences of the benchmark suites).
    """

    frames: int = 100
    width: int = 640
    height: int = 360
    target_size: tuple[float, float] = (48, 32)
    motion: str = "smooth"
    scale_change: float = 0.0
    distractor: bool = False
    camera_jitter: float = 0.0
    camera_pan: float = 0.0
    illumination_change: float = 0.0
    occlusion: bool = False
    target_color: tuple[int, int, int] | None = None
    seed: int = 0
    aspect_change: float = 0.0
    full_occlusion: bool = False
    out_of_view: bool = False
    motion_blur: float = 0.0
    downscale: int = 1
    absences: tuple[Absence, ...] = ()

    def __post_init__(self) -> None:
        def bad(message: str) -> InputError:
            return InputError(f"invalid clip spec: {message}")

        for name in ("frames", "width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise bad(f"{name} must be a positive integer, got {value!r}")
        if self.width < 16 or self.height < 16:
            raise bad(f"frame {self.width}x{self.height} is too small (16x16 at least)")
        if len(self.target_size) != 2 or not all(
            math.isfinite(v) and v >= 2 for v in self.target_size
        ):
            raise bad(f"target_size must be (width, height), at least 2 px, not {self.target_size}")
        if self.motion not in MOTIONS:
            raise bad(f"motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")
        if not (math.isfinite(self.scale_change) and self.scale_change > -0.9):
            raise bad(f"scale_change must be > -0.9, got {self.scale_change}")
        if not (math.isfinite(self.camera_jitter) and self.camera_jitter >= 0):
            raise bad(f"camera_jitter must be >= 0, got {self.camera_jitter}")
        if not (math.isfinite(self.camera_pan) and self.camera_pan >= 0):
            raise bad(f"camera_pan must be >= 0, got {self.camera_pan}")
        if not (math.isfinite(self.illumination_change) and 0 <= self.illumination_change < 1):
            raise bad(f"illumination_change must be in [0, 1), got {self.illumination_change}")
        if self.target_color is not None and (
            len(self.target_color) != 3 or not all(0 <= int(c) <= 255 for c in self.target_color)
        ):
            raise bad(f"target_color must be 3 values in 0..255, got {self.target_color}")
        if not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise bad(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.aspect_change) and self.aspect_change > -0.9):
            raise bad(f"aspect_change must be > -0.9, got {self.aspect_change}")
        if not (math.isfinite(self.motion_blur) and self.motion_blur >= 0):
            raise bad(f"motion_blur must be >= 0, got {self.motion_blur}")
        if not isinstance(self.downscale, int | np.integer) or self.downscale < 1:
            raise bad(f"downscale must be a positive integer, got {self.downscale!r}")
        if self.width // self.downscale < 8 or self.height // self.downscale < 8:
            raise bad(f"downscale {self.downscale} leaves fewer than 8x8 pixels")
        object.__setattr__(self, "absences", tuple(self.absences))
        if self.absences and (self.out_of_view or self.full_occlusion):
            raise bad("absences replace out_of_view and full_occlusion: give one or the other")
        clear = 1  # the first frame the next absence's lead may use
        for absence in self.absences:
            if not isinstance(absence, Absence) or absence.kind not in ABSENCE_KINDS:
                raise bad(f"an absence is an Absence of kind {', '.join(ABSENCE_KINDS)}, "
                          f"not {absence!r}")
            start, length = absence.start, absence.frames
            if not all(isinstance(v, int | np.integer) for v in (start, length)) or length < 1:
                raise bad(f"absence {absence}: start and frames must be integers, frames >= 1")
            if start - ABSENCE_LEAD < clear:
                raise bad(f"absence {absence}: it needs {ABSENCE_LEAD} clear frames after the "
                          "clip's first frame and after the absence before it")
            clear = start + length + ABSENCE_LEAD
        if clear > self.frames:
            raise bad(f"the last absence needs {ABSENCE_LEAD} clear frames before the clip's "
                      f"end (frame {self.frames - 1})")
        w, h = self.target_size
        grow = max(1.0, 1.0 + self.scale_change)
        # The aspect ramp widens and flattens (or narrows and heightens) at constant area.
        stretch = math.sqrt(1.0 + self.aspect_change)
        grow_w, grow_h = grow * max(1.0, stretch), grow * max(1.0, 1.0 / stretch)
        room = 2 * (3 * self.camera_jitter + 1)
        if w * grow_w + room > self.width or h * grow_h + room > self.height:
            raise bad(
                f"a target of up to {w * grow_w:.0f}x{h * grow_h:.0f} px (plus camera shake) "
                f"does not fit a {self.width}x{self.height} frame"
            )


@dataclass(eq=False)
class Clip:
    """A generated clip: ``frames`` (HxWx3 uint8 BGR), ``boxes`` (F, 4) float64 x,y,w,h ground
    truth (0-based, sub-pixel; NaN rows where the target cannot be seen, see the module
    docstring), ``attributes`` (challenge names such as 'Scale Variation'), the distractor's
    boxes when there is one, ``drawn_boxes``, the target's full rectangles (equal to
    ``boxes`` unless the target is hidden or leaves the view; during a camera cut, where it
    would be), and, for a spec with ``absences``, the realised ones: (kind, first frame,
    frames) of each run of absent frames."""

    frames: list[np.ndarray]
    boxes: np.ndarray
    attributes: list[str]
    spec: ClipSpec
    distractor_boxes: np.ndarray | None = None
    drawn_boxes: np.ndarray | None = None
    absences: tuple[tuple[str, int, int], ...] = ()

    def __len__(self) -> int:
        return len(self.frames)


# -- random ingredients ----------------------------------------------------------------------


def _ramp(frames: int) -> np.ndarray:
    """0 -> 1 over the clip, with zero slope at both ends (no jerk at start or end)."""
    if frames == 1:
        return np.zeros(1)
    u = np.arange(frames) / (frames - 1)
    return (1.0 - np.cos(np.pi * u)) / 2.0


def _unit_path(rng: np.random.Generator, frames: int, motion: str) -> np.ndarray:
    """A smooth random path in [-1, 1], one value per frame, built from sines."""
    t = np.arange(frames, dtype=np.float64)
    if motion == "static":
        return np.full(frames, rng.uniform(-0.6, 0.6))
    periods = list(rng.uniform(*_SMOOTH_PERIODS, size=3))
    if motion == "fast":
        periods = list(rng.uniform(*_FAST_PERIODS, size=2)) + periods[:1]
    weights = rng.uniform(0.5, 1.0, size=len(periods))
    phases = rng.uniform(0.0, 2.0 * np.pi, size=len(periods))
    path = sum(
        w * np.sin(2.0 * np.pi * t / p + ph)
        for w, p, ph in zip(weights, periods, phases, strict=True)
    )
    # Dividing by the weights' sum bounds the path by 1 whatever the phases.
    return np.asarray(path / weights.sum())


def _object_path(
    rng: np.random.Generator,
    spec: ClipSpec,
    sizes: np.ndarray,
    margin: float,
) -> np.ndarray:
    """Centres (F, 2) of an object of the given sizes (F, 2) that keep it in the frame."""
    centres = np.empty((spec.frames, 2))
    for axis, extent in enumerate((spec.width, spec.height)):
        half_room = (extent - sizes[:, axis].max()) / 2.0 - margin
        centres[:, axis] = extent / 2.0 + max(half_room, 0.0) * _unit_path(
            rng, spec.frames, spec.motion
        )
    return centres


def _noise_layer(
    rng: np.random.Generator, width: int, height: int, cell: int, channels: int
) -> np.ndarray:
    """Smooth noise with features about ``cell`` px wide: coarse random grid, cubic upsampling."""
    grid_w, grid_h = width // cell + 3, height // cell + 3
    grid = rng.standard_normal((grid_h, grid_w, channels)).astype(np.float32)
    up = cv2.resize(grid, (grid_w * cell, grid_h * cell), interpolation=cv2.INTER_CUBIC)
    up = up.reshape(grid_h * cell, grid_w * cell, channels)
    return up[cell : cell + height, cell : cell + width]  # skip the grid's edge rows


def _background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """An aerial-looking ground texture, uint8 BGR, muted colours (unlike the target)."""
    palette = _TERRAIN_BGR[int(rng.integers(len(_TERRAIN_BGR)))]
    base = (np.asarray(palette) + rng.uniform(-15.0, 15.0, size=3)).astype(np.float32)
    image = np.empty((height, width, 3), np.float32)
    image[:] = base
    for cell, amplitude in ((96, 35.0), (24, 20.0), (6, 10.0)):
        noise = _noise_layer(rng, width, height, cell, 3)
        # Mostly shared across channels (terrain varies in brightness more than in hue),
        # which keeps the ground desaturated.
        luma = noise[..., :1]
        image += amplitude * (0.75 * luma + 0.25 * noise)
    # Roads and field boundaries: long straight structures, as seen from a UAV.
    for _ in range(int(rng.integers(2, 5))):
        p1 = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        p2 = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        grey = float(rng.uniform(110, 170))
        cv2.line(image, p1, p2, (grey, grey, grey), int(rng.integers(3, 9)), cv2.LINE_AA)
    # Bushes, roofs, puddles: blobs of muted colour.
    for _ in range(max(4, width * height // 15000)):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        axes = (int(rng.integers(4, 24)), int(rng.integers(4, 24)))
        colour = tuple(float(c) for c in base * rng.uniform(0.5, 1.3) + rng.uniform(-15, 15, 3))
        angle = float(rng.uniform(0, 180))
        cv2.ellipse(image, centre, axes, angle, 0, 360, colour, -1, cv2.LINE_AA)
    image += rng.normal(0.0, 3.0, size=image.shape).astype(np.float32)  # sensor grain
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _hsv_to_bgr(hue: float, saturation: float, value: float) -> np.ndarray:
    pixel = np.array([[[hue, saturation, value]]], dtype=np.uint8)
    return cv2.cvtColor(pixel, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def _object_texture(
    rng: np.random.Generator,
    width: int,
    height: int,
    hue: float,
    solid: tuple[int, int, int] | None,
) -> np.ndarray:
    """A vehicle-like patch as premultiplied BGRA float32 (alpha 1 everywhere)."""
    texture = np.ones((height, width, 4), np.float32)
    if solid is not None:
        texture[..., :3] = np.asarray(solid, np.float32)
        return texture
    base = _hsv_to_bgr(hue, rng.uniform(170, 255), rng.uniform(150, 230))
    shade = 1.0 + 0.15 * _noise_layer(rng, width, height, max(2, min(width, height) // 3), 1)
    colour = base * shade
    # Panels (windows, roof stripes) give the patch inner structure to lock on to.
    for _ in range(int(rng.integers(2, 5))):
        x0, x1 = sorted(rng.integers(0, width, size=2))
        y0, y1 = sorted(rng.integers(0, height, size=2))
        colour[y0 : y1 + 1, x0 : x1 + 1] *= rng.uniform(0.5, 1.3)
    colour += rng.normal(0.0, 5.0, size=colour.shape).astype(np.float32)
    # A dark border, as a car's outline or shadow, separates the patch from the ground.
    border = max(1, round(0.08 * min(width, height)))
    dark = base * 0.3
    colour[:border] = dark
    colour[-border:] = dark
    colour[:, :border] = dark
    colour[:, -border:] = dark
    texture[..., :3] = np.clip(colour, 0, 255)
    return texture


def _occluder_texture(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A tree-crown-like dark green blob as premultiplied BGRA float32 with a soft oval alpha."""
    alpha = np.zeros((height, width), np.float32)
    cv2.ellipse(alpha, (width // 2, height // 2), (width // 2, height // 2), 0, 0, 360, 1.0, -1)
    alpha = cv2.GaussianBlur(alpha, (0, 0), max(0.8, min(width, height) / 20))
    green = np.array([40.0, 90.0, 45.0], np.float32) * rng.uniform(0.8, 1.2)
    colour = green * (1.0 + 0.25 * _noise_layer(rng, width, height, 4, 1))
    texture = np.empty((height, width, 4), np.float32)
    texture[..., :3] = np.clip(colour, 0, 255) * alpha[..., None]
    texture[..., 3] = alpha
    return texture


def _cover_texture(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A roof-like opaque slab as premultiplied BGRA float32 (alpha 1 everywhere).

    Opaque to its edges, unlike the tree crown: where it lies over the target, nothing of the
    target shows through, so "fully hidden" is a fact of the pixels, not a judgement.
    """
    grey = rng.uniform(90, 150)
    tint = np.array([grey, grey * rng.uniform(0.9, 1.05), grey * rng.uniform(1.0, 1.2)])
    colour = tint.astype(np.float32) * (
        1.0 + 0.12 * _noise_layer(rng, width, height, max(2, min(width, height) // 4), 1)
    )
    # Roof ridges: a few darker lines across the short side.
    for x in rng.integers(0, width, size=int(rng.integers(1, 4))):
        colour[:, int(x)] *= 0.7
    texture = np.ones((height, width, 4), np.float32)
    texture[..., :3] = np.clip(colour, 0, 255)
    return texture


def _window(frames: int, fractions: tuple[float, float]) -> tuple[int, int]:
    """Frame range [start, stop) covering the given fractions of the clip, never frame 0."""
    start = max(1, int(fractions[0] * frames))
    return start, max(int(fractions[1] * frames), start + 1)


def _bump(start: int, stop: int, frames: int) -> np.ndarray:
    """0 outside [start, stop), rising smoothly to a plateau of 1 over the middle of it."""
    bump = np.zeros(frames)
    t = np.arange(start, stop)
    u = (t - start + 1) / (stop - start + 1)
    rise = np.clip(1.6 * np.sin(np.pi * u), 0.0, 1.0)
    bump[start:stop] = rise * rise * (3.0 - 2.0 * rise)  # smoothstep: no jerk at the plateau
    return bump


def _exit_offsets(rng: np.random.Generator, spec: ClipSpec, boxes: np.ndarray) -> np.ndarray:
    """(F, 2) px added to the target's position so that it leaves the view and comes back.

    Across a random edge; on the plateau of the excursion the whole box is at least a quarter
    of its size beyond that edge.
    """
    start, stop = _window(spec.frames, _EXIT_WINDOW)
    bump = _bump(start, stop, spec.frames)
    edge = int(rng.integers(4))  # 0 left, 1 right, 2 top, 3 bottom
    axis = 0 if edge < 2 else 1
    extent = spec.width if axis == 0 else spec.height
    span = boxes[start:stop]
    low, size = span[:, axis], span[:, 2 + axis]
    pad = 0.25 * size.max() + 1.0
    if edge in (0, 2):  # towards 0: the far side (low + size) must pass below 0
        distance = -(low + size + pad).max()
    else:  # towards the far edge: the near side (low) must pass beyond the extent
        distance = (extent - low + pad).max()
    offsets = np.zeros((spec.frames, 2))
    offsets[:, axis] = distance * bump
    return offsets


def _cover_boxes(
    rng: np.random.Generator, spec: ClipSpec, boxes: np.ndarray
) -> tuple[dict[int, np.ndarray], tuple[int, int]]:
    """Where the cover lies in each frame of its passage, and its size (w, h) in px.

    A ground object seen by a camera that follows the target slides across the target's image
    position: it enters touching one side of the target, passes over it and leaves touching the
    other. Three times the target's width, it hides the target fully for the middle third or so
    of its passage.
    """
    start, stop = _window(spec.frames, _COVER_WINDOW)
    span = boxes[start:stop]
    c_w = math.ceil(3.0 * span[:, 2].max())
    c_h = math.ceil(1.5 * span[:, 3].max() + 4.0)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    covers = {}
    for t in range(start, stop):
        u = (t - start) / max(stop - start - 1, 1)
        cx, cy = boxes[t, :2] + boxes[t, 2:] / 2
        reach = (boxes[t, 2] + c_w) / 2
        ox = cx + side * reach * (2 * u - 1)
        covers[t] = np.array([ox - c_w / 2, cy - c_h / 2, float(c_w), float(c_h)])
    return covers, (c_w, c_h)


def _hidden_by(box: np.ndarray, cover: np.ndarray) -> bool:
    """Whether every pixel the box touches lies inside the cover, 1 px in from its edges.

    The 1 px margin leaves out the cover's own edge pixels, which are only partly opaque after
    resampling; so a frame said to be hidden shows nothing of the target.
    """
    x0, y0 = math.floor(box[0]), math.floor(box[1])
    x1, y1 = math.ceil(box[0] + box[2]), math.ceil(box[1] + box[3])
    return bool(
        x0 >= cover[0] + 1
        and y0 >= cover[1] + 1
        and x1 <= cover[0] + cover[2] - 1
        and y1 <= cover[1] + cover[3] - 1
    )


def _visible_part(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Boxes clipped to the frame; NaN rows where nothing of the box is inside it."""
    x0 = np.clip(boxes[:, 0], 0.0, width)
    y0 = np.clip(boxes[:, 1], 0.0, height)
    x1 = np.clip(boxes[:, 0] + boxes[:, 2], 0.0, width)
    y1 = np.clip(boxes[:, 1] + boxes[:, 3], 0.0, height)
    clipped = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
    # Boxes inside the frame are kept as they are (x + w - x is not always w in floating point).
    out = boxes.copy()
    partly = (x0 != boxes[:, 0]) | (y0 != boxes[:, 1]) | (x1 != boxes[:, 0] + boxes[:, 2]) | (
        y1 != boxes[:, 1] + boxes[:, 3]
    )
    out[partly] = clipped[partly]
    out[(x1 <= x0) | (y1 <= y0)] = np.nan
    return out


def _blur_kernel(length: float, direction: np.ndarray) -> np.ndarray:
    """A normalised linear motion-blur kernel: a segment of ``length`` px along ``direction``.

    Points densely sampled along the segment are splatted bilinearly, which gives sub-pixel
    lengths and any angle without aliasing (cv2.line draws anti-aliased lines in 8 bit only).
    """
    size = 2 * math.ceil(length / 2) + 3
    kernel = np.zeros((size, size), np.float64)
    centre = (size - 1) / 2.0
    for s in np.linspace(-length / 2.0, length / 2.0, 4 * math.ceil(length) + 1):
        px, py = centre + s * direction[0], centre + s * direction[1]
        ix, iy = math.floor(px), math.floor(py)
        fx, fy = px - ix, py - iy
        kernel[iy, ix] += (1 - fx) * (1 - fy)
        kernel[iy, ix + 1] += fx * (1 - fy)
        kernel[iy + 1, ix] += (1 - fx) * fy
        kernel[iy + 1, ix + 1] += fx * fy
    return (kernel / kernel.sum()).astype(np.float32)


def _motion_directions(boxes: np.ndarray) -> np.ndarray:
    """(F, 2) unit vectors of the target's image motion into each frame (frame 0: frame 1's)."""
    centres = boxes[:, :2] + boxes[:, 2:] / 2.0
    steps = np.diff(centres, axis=0, prepend=centres[:1])
    if len(steps) > 1:
        steps[0] = steps[1]
    norms = np.linalg.norm(steps, axis=1, keepdims=True)
    # A target at rest (static motion, no shake) gets horizontal blur, as from a camera pan.
    return np.where(norms > 1e-9, steps / np.maximum(norms, 1e-9), np.array([[1.0, 0.0]]))


# -- rendering -------------------------------------------------------------------------------


def _paste(frame: np.ndarray, texture: np.ndarray, box: np.ndarray) -> None:
    """Composite a premultiplied BGRA texture onto ``frame`` over the sub-pixel box, in place.

    Only the box's pixel bounds are touched. The texture is never smaller than the box (it is
    made at the largest size the object reaches, and reduced with area averaging when much
    larger), so bilinear sampling with a zero border gives each pixel its coverage: 1 fully
    inside, 0 fully outside, a fraction on the edge. Upsampling would smear edges outward.
    """
    x, y, w, h = (float(v) for v in box)
    frame_h, frame_w = frame.shape[:2]
    x0, y0 = max(math.floor(x), 0), max(math.floor(y), 0)
    x1, y1 = min(math.ceil(x + w), frame_w), min(math.ceil(y + h), frame_h)
    if x1 <= x0 or y1 <= y0:
        return
    need_w, need_h = math.ceil(w), math.ceil(h)
    source = texture
    if texture.shape[1] > 1.5 * need_w or texture.shape[0] > 1.5 * need_h:
        source = cv2.resize(texture, (need_w, need_h), interpolation=cv2.INTER_AREA)
    sx, sy = source.shape[1] / w, source.shape[0] / h
    # Inverse map, destination pixel centre -> source pixel centre, both pixel-centre based.
    matrix = np.array(
        [[sx, 0.0, (x0 + 0.5 - x) * sx - 0.5], [0.0, sy, (y0 + 0.5 - y) * sy - 0.5]]
    )
    patch = cv2.warpAffine(
        source,
        matrix,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0.0, 0.0, 0.0, 0.0),
    )
    roi = frame[y0:y1, x0:x1].astype(np.float32)
    out = patch[..., :3] + (1.0 - patch[..., 3:4]) * roi
    frame[y0:y1, x0:x1] = np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _camera_offsets(rng: np.random.Generator, spec: ClipSpec) -> tuple[np.ndarray, np.ndarray]:
    """(pan, shake), each (F, 2) px: where the camera looks relative to frame 0."""
    direction = rng.uniform(0.0, 2.0 * np.pi)
    progress = np.arange(spec.frames) / max(spec.frames - 1, 1)
    pan = spec.camera_pan * progress[:, None] * np.array([np.cos(direction), np.sin(direction)])
    # Clipped at 3 sigma so that the in-frame margin for the target is a hard bound.
    shake = spec.camera_jitter * np.clip(rng.standard_normal((spec.frames, 2)), -3.0, 3.0)
    return pan, shake


def _attributes(
    spec: ClipSpec,
    boxes: np.ndarray,
    hidden: np.ndarray,
    outside: np.ndarray,
    excursion: np.ndarray,
    cut: np.ndarray | None = None,
) -> list[str]:
    """Challenge tags from the drawn boxes (full rectangles) and the realised absences.

    ``hidden``: frames where the cover hides the target completely; ``outside``: frames where
    some part of the target is outside the frame; ``excursion``: frames of the trip out of
    the view and back, and of camera cuts; ``cut``: frames that show other ground.
    """
    areas = boxes[:, 2] * boxes[:, 3]
    ratio = np.sqrt(areas / areas[0])
    centres = boxes[:, :2] + boxes[:, 2:] / 2.0
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1) if len(boxes) > 1 else np.zeros(1)
    if excursion.any() and len(boxes) > 1:
        # The excursion out of the view is fast by design in a short clip; the target's own
        # motion is judged outside it.
        own = ~excursion[:-1] & ~excursion[1:]
        steps = steps[own] if own.any() else np.zeros(1)
    tags = []
    if max(ratio.max(), 1.0 / ratio.min()) >= SCALE_VARIATION_RATIO:
        tags.append(SCALE_VARIATION)
    if steps.max() > FAST_MOTION_PX:
        tags.append(FAST_MOTION)
    if spec.distractor:
        tags.append(SIMILAR_OBJECT)
    if spec.camera_jitter > 0 or spec.camera_pan > 0:
        tags.append(CAMERA_MOTION)
    if spec.occlusion:
        tags.append(PARTIAL_OCCLUSION)
    if spec.illumination_change > 0:
        tags.append(ILLUMINATION_VARIATION)
    if areas.min() < LOW_RESOLUTION_AREA or spec.downscale > 1:
        tags.append(LOW_RESOLUTION)
    aspect = (boxes[:, 2] / boxes[:, 3]) / (boxes[0, 2] / boxes[0, 3])
    if max(aspect.max(), 1.0 / aspect.min()) >= ASPECT_RATIO_CHANGE_RATIO:
        tags.append(ASPECT_RATIO_CHANGE)
    if hidden.any():
        tags.append(FULL_OCCLUSION)
    if outside.any():
        tags.append(OUT_OF_VIEW)
    if spec.motion_blur > 0 and len(boxes) > 1:
        tags.append(MOTION_BLUR)
    if cut is not None and cut.any():
        tags.append(CAMERA_CUT)
    return tags


def _boxes(centres: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    return np.concatenate([centres - sizes / 2.0, sizes], axis=1)


def _overlap(a: np.ndarray, b: np.ndarray, inflate: float) -> bool:
    """Whether boxes a and b, each grown by ``inflate`` times its size around its centre, meet."""
    ca, cb = a[:2] + a[2:] / 2, b[:2] + b[2:] / 2
    reach = (a[2:] + b[2:]) / 2 * inflate
    return bool(np.all(np.abs(ca - cb) < reach))


@dataclass
class Layer:
    """One pasted object: its texture and its box per frame (frames it is absent from: none)."""

    texture: np.ndarray
    boxes: dict[int, np.ndarray] | np.ndarray


def _target_path(spec: ClipSpec, rngs: dict[str, np.random.Generator]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """(sizes, boxes, pan, shake, margin, excursion): the target's size and drawn box per
    frame, the camera's pan and shake, the path's margin, and the frames it is led out."""
    frames_n = spec.frames
    scale = 1.0 + spec.scale_change * _ramp(frames_n)
    sizes = scale[:, None] * np.asarray(spec.target_size, np.float64)
    if spec.aspect_change:
        stretch = np.sqrt(1.0 + spec.aspect_change * _ramp(frames_n))
        sizes[:, 0] *= stretch
        sizes[:, 1] /= stretch
    pan, shake = _camera_offsets(rngs["camera"], spec)
    # The target's own path leaves room for the shake added on top; +1 px keeps edge pixels
    # that are only partly covered inside the frame as well.
    margin = 3.0 * spec.camera_jitter + 1.0
    boxes = _boxes(_object_path(rngs["path"], spec, sizes, margin) + shake, sizes)
    excursion = np.zeros(frames_n, dtype=bool)
    if spec.out_of_view:
        offsets = _exit_offsets(rngs["exit"], spec, boxes)
        boxes[:, :2] += offsets
        excursion = np.any(offsets != 0, axis=1)
    return sizes, boxes, pan, shake, margin, excursion


def _distractor_layer(spec: ClipSpec, rng: np.random.Generator, sizes: np.ndarray,
                      boxes: np.ndarray, shake: np.ndarray, margin: float,
                      target_hue: float) -> Layer:
    d_sizes = sizes * rng.uniform(0.85, 1.15)
    # A few tries for a start well clear of the target, so the first frame (where the
    # tracker is initialised) is unambiguous; afterwards the paths may cross.
    for _ in range(20):
        d_boxes = _boxes(_object_path(rng, spec, d_sizes, margin) + shake, d_sizes)
        if not _overlap(boxes[0], d_boxes[0], inflate=1.5):
            break
    hue = (target_hue + rng.uniform(-8, 8)) % 180
    texture = _object_texture(
        rng, math.ceil(d_sizes[:, 0].max()), math.ceil(d_sizes[:, 1].max()), hue,
        spec.target_color,
    )
    return Layer(texture, d_boxes)


def _occluder_layer(spec: ClipSpec, rng: np.random.Generator, boxes: np.ndarray) -> Layer:
    """A bar that crosses the target in the middle third of the clip."""
    frames_n = spec.frames
    o_w, o_h = 0.6 * spec.target_size[0], 1.5 * spec.target_size[1]
    texture = _occluder_texture(rng, math.ceil(o_w), math.ceil(o_h))
    start, stop = int(0.35 * frames_n), max(int(0.65 * frames_n), int(0.35 * frames_n) + 1)
    side = 1.0 if rng.uniform() < 0.5 else -1.0  # crossing left-to-right or back
    return Layer(texture, crossing_boxes(boxes, start, stop, (o_w, o_h), side))


def crossing_boxes(boxes: np.ndarray, start: int, stop: int, size: tuple[float, float],
                   side: float, lift: float = 0.0) -> dict[int, np.ndarray]:
    """Boxes of an occluder of ``size`` that crosses the target's ``boxes`` from one side to
    the other (``side`` +1: left to right) over frames start..stop-1, ``lift`` px below its
    centre line."""
    o_w, o_h = size
    crossing: dict[int, np.ndarray] = {}
    for t in range(start, stop):
        u = (t - start) / max(stop - start - 1, 1)
        cx, cy = boxes[t, :2] + boxes[t, 2:] / 2
        reach = (boxes[t, 2] + o_w) / 2
        ox = cx + side * reach * (2 * u - 1)
        crossing[t] = np.array([ox - o_w / 2, cy + lift - o_h / 2, o_w, o_h])
    return crossing


# -- planned absences ------------------------------------------------------------------------


@dataclass
class AbsencePlan:
    """Where a spec's planned absences put things (:func:`plan_absences`).

    ``boxes``: the target's drawn boxes, its exits and the new path after each cut included;
    ``camera``: (F, 2) px added to the camera's position from the end of each cut on (the view
    comes back shifted); ``cuts``: the [start, stop) frames of each cut; ``covers``: each
    cover's box per frame and its size (w, h); ``excursion``: the frames of the exits and cuts,
    whose motion is no motion of the target's own.
    """

    boxes: np.ndarray
    camera: np.ndarray
    cuts: list[tuple[int, int]]
    covers: list[tuple[dict[int, np.ndarray], tuple[int, int]]]
    excursion: np.ndarray

    def cut_frames(self) -> np.ndarray:
        """(F,) True on the frames that show other ground."""
        cut = np.zeros(len(self.boxes), dtype=bool)
        for start, stop in self.cuts:
            cut[start:stop] = True
        return cut

    def hidden(self) -> np.ndarray:
        """(F,) True where a cover hides the target completely."""
        hidden = np.zeros(len(self.boxes), dtype=bool)
        for boxes, _ in self.covers:
            for t, cover in boxes.items():
                hidden[t] |= _hidden_by(self.boxes[t], cover)
        return hidden

    def target_frames(self) -> dict[int, np.ndarray] | np.ndarray:
        """The target layer's boxes: every frame but those of the cuts."""
        if not self.cuts:
            return self.boxes
        cut = self.cut_frames()
        return {t: self.boxes[t] for t in range(len(self.boxes)) if not cut[t]}


def _smoothstep(u: np.ndarray) -> np.ndarray:
    return u * u * (3.0 - 2.0 * u)


def _exit_plan(spec: ClipSpec, boxes: np.ndarray, start: int, stop: int) -> np.ndarray:
    """(F, 2) px that take the target out across the frame edge nearest to it at ``start`` and
    back: over the plateau start..stop-1 its box lies a quarter of its size (+1 px) beyond that
    edge, and over the EXIT_RAMP frames on each side it moves there and back smoothly."""
    box = boxes[start]
    gaps = (box[0], spec.width - box[0] - box[2], box[1], spec.height - box[1] - box[3])
    edge = int(np.argmin(gaps))  # 0 left, 1 right, 2 top, 3 bottom
    axis = 0 if edge < 2 else 1
    extent = spec.width if axis == 0 else spec.height
    low, size = boxes[:, axis], boxes[:, 2 + axis]
    pad = 0.25 * size + 1.0
    # Per frame, the shift that puts the box just beyond the edge.
    beyond = -(low + size + pad) if edge in (0, 2) else extent - low + pad
    offsets = np.zeros((spec.frames, 2))
    offsets[start:stop, axis] = beyond[start:stop]
    ramp = _smoothstep(np.arange(1, EXIT_RAMP + 1) / (EXIT_RAMP + 1))
    offsets[start - EXIT_RAMP:start, axis] = ramp * beyond[start]
    offsets[stop:stop + EXIT_RAMP, axis] = ramp[::-1] * beyond[stop - 1]
    return offsets


def _cover_plan(spec: ClipSpec, boxes: np.ndarray, start: int, stop: int, side: float
                ) -> tuple[dict[int, np.ndarray], tuple[int, int]]:
    """A cover three times the target's width that slides over it from one side (``side``
    +1: from the left) over the COVER_SLIDE frames before ``start``, lies over it, 2 px in
    from the cover's edges, while it drifts to the other end of the cover over frames
    start..stop-1, and slides off over the COVER_SLIDE after; its boxes and size (w, h)."""
    lo, hi = start - COVER_SLIDE, stop + COVER_SLIDE
    span = boxes[lo:hi]
    c_w = math.ceil(3.0 * span[:, 2].max())
    c_h = math.ceil(1.5 * span[:, 3].max() + 4.0)
    covers = {}
    for t in range(lo, hi):
        cx, cy = boxes[t, :2] + boxes[t, 2:] / 2
        reach = (boxes[t, 2] + c_w) / 2  # the cover's centre this far off: they just touch
        hold = (c_w - boxes[t, 2]) / 2 - 2.0  # this far off: the box is 2 px inside it
        if t < start:
            u = (t - lo + 1) / (COVER_SLIDE + 1)
            offset = -(reach + (hold - reach) * u)
        elif t < stop:
            offset = -hold + 2.0 * hold * (t - start) / max(stop - start - 1, 1)
        else:
            u = (t - stop + 1) / (COVER_SLIDE + 1)
            offset = hold + (reach - hold) * u
        ox = cx - side * offset
        covers[t] = np.array([ox - c_w / 2, cy - c_h / 2, float(c_w), float(c_h)])
    return covers, (c_w, c_h)


def _path_elsewhere(rng: np.random.Generator, spec: ClipSpec, sizes: np.ndarray,
                    boxes: np.ndarray, shake: np.ndarray, margin: float, start: int,
                    stop: int) -> np.ndarray:
    """A new path for the target whose box at ``stop`` (the cut's end) lies far from where it
    was before the cut: the first of a few draws whose centre is a quarter of the frame's
    diagonal away, else the farthest."""
    before = boxes[start - 1, :2] + boxes[start - 1, 2:] / 2
    far = _CUT_JUMP_SHARE * math.hypot(spec.width, spec.height)
    best, best_distance = boxes, -1.0
    for _ in range(20):
        path = _boxes(_object_path(rng, spec, sizes, margin) + shake, sizes)
        distance = float(np.linalg.norm(path[stop, :2] + path[stop, 2:] / 2 - before))
        if distance > best_distance:
            best, best_distance = path, distance
        if distance >= far:
            break
    return best


def plan_absences(spec: ClipSpec, rng: np.random.Generator, sizes: np.ndarray,
                  boxes: np.ndarray, shake: np.ndarray, margin: float) -> AbsencePlan:
    """The geometry of ``spec.absences`` over the target's drawn ``boxes`` (its path and
    ``sizes``, the camera's ``shake`` and the path's ``margin``), in time order: a cut draws
    the target's path anew from its first frame on, an exit shifts the boxes of its frames, a
    cover follows them. Generated and real clips share it."""
    boxes = boxes.copy()
    camera = np.zeros((spec.frames, 2))
    excursion = np.zeros(spec.frames, dtype=bool)
    plan = AbsencePlan(boxes, camera, [], [], excursion)
    for absence in spec.absences:
        start, stop = absence.start, absence.start + absence.frames
        if absence.kind == CUT_AWAY:
            path = _path_elsewhere(rng, spec, sizes, boxes, shake, margin, start, stop)
            boxes[start:] = path[start:]
            angle = rng.uniform(0.0, 2.0 * np.pi)
            camera[stop:] += rng.uniform(*_CUT_SHIFT) * np.array([np.cos(angle), np.sin(angle)])
            plan.cuts.append((start, stop))
            excursion[start:stop] = True
        elif absence.kind == LEAVES_VIEW:
            boxes[:, :2] += _exit_plan(spec, boxes, start, stop)
            excursion[start - EXIT_RAMP:stop + EXIT_RAMP] = True
        else:
            side = 1.0 if rng.uniform() < 0.5 else -1.0
            plan.covers.append(_cover_plan(spec, boxes, start, stop, side))
    return plan


def absence_runs(truth: np.ndarray, cut: np.ndarray, hidden: np.ndarray
                 ) -> tuple[tuple[str, int, int], ...]:
    """(kind, first frame, frames) of each run of NaN rows in ``truth``: a camera cut where a
    frame of the run shows other ground, a full occlusion where the cover hides the target,
    else out of view."""
    missing = np.isnan(truth).any(axis=1)
    runs = []
    t = 0
    while t < len(missing):
        if not missing[t]:
            t += 1
            continue
        first = t
        while t < len(missing) and missing[t]:
            t += 1
        kind = CUT_AWAY if cut[first:t].any() else HIDDEN if hidden[first:t].any() else LEAVES_VIEW
        runs.append((kind, first, t - first))
    return tuple(runs)


def paste_layers(frame: np.ndarray, layers: list[Layer], t: int) -> None:
    """Paste frame ``t`` of every layer that is in it, bottom to top."""
    for layer in layers:
        if isinstance(layer.boxes, np.ndarray) or t in layer.boxes:
            _paste(frame, layer.texture, layer.boxes[t])


def _render_frames(spec: ClipSpec, rng: np.random.Generator, camera: np.ndarray,
                   layers: list[Layer], blur_directions: np.ndarray | None,
                   cuts: Sequence[tuple[int, int]] = (),
                   elsewhere: np.random.Generator | None = None) -> list[np.ndarray]:
    """Each frame: a translated view of one background canvas (during each of the ``cuts``,
    [start, stop) frames, of another one drawn from ``elsewhere``), the layers pasted bottom to
    top, then blur, low resolution and the illumination ramp."""
    frames_n, width, height = spec.frames, spec.width, spec.height
    # Background canvas covering every camera position, so each frame is a translated view.
    left = math.floor(camera[:, 0].min()) - 1
    top = math.floor(camera[:, 1].min()) - 1
    canvas_w = math.ceil(camera[:, 0].max()) - left + width + 2
    canvas_h = math.ceil(camera[:, 1].max()) - top + height + 2
    first_ground = _background(rng, canvas_w, canvas_h)
    grounds = [first_ground] * frames_n
    for start, stop in cuts:
        assert elsewhere is not None
        grounds[start:stop] = [_background(elsewhere, canvas_w, canvas_h)] * (stop - start)
    gains = 1.0 - spec.illumination_change * _ramp(frames_n)

    frames: list[np.ndarray] = []
    for t in range(frames_n):
        canvas = grounds[t]
        dx, dy = camera[t, 0] - left, camera[t, 1] - top
        if dx.is_integer() and dy.is_integer():
            # Whole-pixel offset (e.g. a still camera): a crop, no resampling blur.
            frame = canvas[int(dy) : int(dy) + height, int(dx) : int(dx) + width].copy()
        else:
            view = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
            frame = cv2.warpAffine(
                canvas, view, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            )
        paste_layers(frame, layers, t)
        if blur_directions is not None and t > 0:
            kernel = _blur_kernel(spec.motion_blur, blur_directions[t])
            frame = cv2.filter2D(frame, -1, kernel, borderType=cv2.BORDER_REFLECT)
        if spec.downscale > 1:
            small = (width // spec.downscale, height // spec.downscale)
            frame = cv2.resize(frame, small, interpolation=cv2.INTER_AREA)
            frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_LINEAR)
        if gains[t] != 1.0:
            frame = cv2.convertScaleAbs(frame, alpha=float(gains[t]))
        frames.append(frame)
    return frames


def generate_clip(spec: ClipSpec) -> Clip:
    """Render the clip ``spec`` describes (deterministic; see the module docstring)."""
    children = np.random.SeedSequence(int(spec.seed)).spawn(len(_STREAMS))
    rngs = {
        name: np.random.default_rng(child) for name, child in zip(_STREAMS, children, strict=True)
    }
    width, height = spec.width, spec.height
    sizes, boxes, pan, shake, margin, excursion = _target_path(spec, rngs)
    plan = None
    if spec.absences:
        plan = plan_absences(spec, rngs["absence"], sizes, boxes, shake, margin)
        boxes, excursion = plan.boxes, excursion | plan.excursion
    target_hue = float(rngs["target"].uniform(0, 180))
    target = Layer(_object_texture(rngs["target"], math.ceil(sizes[:, 0].max()),
                                    math.ceil(sizes[:, 1].max()), target_hue,
                                    spec.target_color),
                   boxes if plan is None else plan.target_frames())
    distractor = (_distractor_layer(spec, rngs["distractor"], sizes, boxes, shake, margin,
                                    target_hue) if spec.distractor else None)
    occluder = _occluder_layer(spec, rngs["occluder"], boxes) if spec.occlusion else None
    cover_boxes: dict[int, np.ndarray] = {}
    cover = None
    if spec.full_occlusion:
        cover_boxes, (c_w, c_h) = _cover_boxes(rngs["cover"], spec, boxes)
        cover = Layer(_cover_texture(rngs["cover"], c_w, c_h), cover_boxes)
    hidden = np.array([t in cover_boxes and _hidden_by(boxes[t], cover_boxes[t])
                       for t in range(spec.frames)], dtype=bool)
    cut = np.zeros(spec.frames, dtype=bool)
    covers: list[Layer] = []
    camera = pan + shake
    if plan is not None:
        covers = [Layer(_cover_texture(rngs["elsewhere"], w, h), boxes_)
                  for boxes_, (w, h) in plan.covers]
        hidden, cut, camera = plan.hidden(), plan.cut_frames(), camera + plan.camera
    outside = (
        (boxes[:, 0] < 0)
        | (boxes[:, 1] < 0)
        | (boxes[:, 0] + boxes[:, 2] > width)
        | (boxes[:, 1] + boxes[:, 3] > height)
    )
    blur_directions = _motion_directions(boxes) if spec.motion_blur > 0 else None
    # The target goes on top of the distractor: its rectangle is always fully visible.
    layers = [layer for layer in (distractor, target, occluder, cover, *covers)
              if layer is not None]
    frames = _render_frames(spec, rngs["background"], camera, layers, blur_directions,
                            [] if plan is None else plan.cuts, rngs["elsewhere"])

    truth = boxes
    if hidden.any() or outside.any() or cut.any():
        truth = _visible_part(boxes, width, height)
        truth[hidden | cut] = np.nan
    return Clip(
        frames=frames,
        boxes=truth,
        attributes=_attributes(spec, boxes, hidden, outside & ~cut, excursion, cut),
        spec=spec,
        distractor_boxes=None if distractor is None else distractor.boxes,
        drawn_boxes=boxes,
        absences=() if plan is None else absence_runs(truth, cut, hidden),
    )


# -- writing ---------------------------------------------------------------------------------


def write_video(clip: Clip, path: str | os.PathLike[str], fps: float = 30.0) -> Path:
    """Write the clip as .mp4 (mp4v) or .avi (MJPG) and check it reads back whole.

    Raises InputError if the file cannot be written, MttError if the written video does not
    read back with the clip's frame count (a broken or missing codec). Compression changes
    pixel values; the boxes still apply.
    """
    height, width = clip.frames[0].shape[:2]
    staged = StagedFile(path, keep_suffix=True)
    try:
        with open_writer(staged.tmp, fps, (width, height)) as writer:
            for frame in clip.frames:
                writer.write(frame)
        count = count_video_frames(staged.tmp)
        if count != len(clip.frames):
            raise MttError(f"{staged.path}: wrote {len(clip.frames)} frames but {count} read "
                           "back (codec problem or full disk?)")
        return staged.commit()
    finally:
        staged.discard()


def _prepare_image_folder(folder: Path, overwrite: bool) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create folder ({exc.strerror or exc})") from None
    old = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
    if old and not overwrite:
        # Stale frames from a longer clip would be read as part of this one.
        raise InputError(
            f"{folder}: already holds {len(old)} images; choose an empty folder or overwrite"
        )
    for p in old:
        p.unlink()


def _write_image(path: Path, image: np.ndarray, params: list[int]) -> None:
    ok, data = cv2.imencode(path.suffix, image, params)
    if not ok:
        raise InputError(f"{path}: cannot encode image")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None


def write_otb_sequence(
    clip: Clip, folder: str | os.PathLike[str], overwrite: bool = False
) -> Path:
    """Write an OTB-style sequence: ``folder/img/0001.jpg ...`` and ``groundtruth_rect.txt``.

    Ground-truth lines are "x,y,w,h" with the clip's 0-based sub-pixel values (3 decimals), as
    :func:`mtt_runtime.frontends.video.read_boxes` reads them. Frames are numbered from 1 as in
    OTB. With ``overwrite``, images already in ``img/`` are deleted first; otherwise they are
    an error.
    """
    root = Path(folder)
    images = root / "img"
    _prepare_image_folder(images, overwrite)
    digits = max(4, len(str(len(clip.frames))))
    for number, frame in enumerate(clip.frames, start=1):
        _write_image(images / f"{number:0{digits}d}.jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
    lines = "".join(",".join(f"{v:.3f}" for v in box) + "\n" for box in clip.boxes)
    try:
        (root / "groundtruth_rect.txt").write_text(lines, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{root}: cannot write groundtruth ({exc.strerror or exc})") from None
    return root


def write_frames_folder(
    clip: Clip, folder: str | os.PathLike[str], ext: str = ".png", overwrite: bool = False
) -> Path:
    """Write the frames as ``folder/00000.png ...``, numbered from 0 like ``Frame.index``.

    PNG (the default) is lossless, so the frames read back bit-exact. ``ext`` is one of
    .png/.jpg/.jpeg/.bmp. ``overwrite`` as in :func:`write_otb_sequence`.
    """
    suffix = ext if ext.startswith(".") else f".{ext}"
    if suffix.lower() not in IMAGE_EXTENSIONS:
        raise InputError(f"unsupported image extension {ext!r}; use {', '.join(IMAGE_EXTENSIONS)}")
    root = Path(folder)
    _prepare_image_folder(root, overwrite)
    digits = max(5, len(str(len(clip.frames) - 1)))
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix.lower() in (".jpg", ".jpeg") else []
    for index, frame in enumerate(clip.frames):
        _write_image(root / f"{index:0{digits}d}{suffix}", frame, params)
    return root
