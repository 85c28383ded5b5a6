"""Where the crops go and how big they are: the box conventions, the template and search sides,
and the bilinear crop itself.

Everything here follows ``design/model-spec.md`` ("Conventions", "Geometry"). Numbers come from
:class:`TrackingConstants`, never literals. Units: "frame pixels" are pixels of the video frame;
"crop pixels" are pixels of the 287x287 search crop, with offsets measured from the crop centre
pixel (287-1)/2 = 143.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .constants import TrackingConstants
from .subwindow import crop_subwindow_into, subwindow_side
from .tracking_rules import MTT_RULES, TrackingRules

__all__ = [
    "box_problem",
    "box_to_center",
    "center_to_box",
    "channel_mean",
    "context_size",
    "crop",
    "crop_into",
    "crop_sides",
    "crop_with_rules",
    "first_context",
    "frame_problem",
    "pysot_center_to_box",
    "report_box",
    "search_side",
]

# A box side below one pixel holds no image of its target; one over twice its frame side is no
# target in this frame (and would make the aids' windows, cut about it, grow without bound).
MIN_BOX_SIDE = 1.0
MAX_BOX_FRAMES = 2.0
# What crop_into reads without converting values (float frames are taken as 0..255, like uint8).
FRAME_DTYPES = (np.dtype(np.uint8), np.dtype(np.float32), np.dtype(np.float64))

# --------------------------------------------------------------------------------------------
# Boxes and crop sizes


def context_size(w: float, h: float, context_amount: float) -> float:
    """Template-crop side s_z = sqrt((w + c(w+h)) * (h + c(w+h))) in frame pixels."""
    pad = context_amount * (w + h)
    return math.sqrt((w + pad) * (h + pad))


def crop_sides(w: float, h: float, constants: TrackingConstants) -> tuple[float, float, float]:
    """(s_z, s_x, scale_z) for a target of size (w, h): template side, search side, crop scale.

    scale_z = template_size / s_z converts frame pixels to crop pixels (same for both crops,
    since s_x = s_z * search_size / template_size).
    """
    s_z = context_size(w, h, constants.context_amount)
    if not (math.isfinite(s_z) and s_z > 0.0):
        raise ValueError(f"degenerate target size ({w}, {h})")
    s_x = s_z * constants.search_size / constants.template_size
    return s_z, s_x, constants.template_size / s_z


def first_context(w: float, h: float, constants: TrackingConstants,
                  rules: TrackingRules = MTT_RULES) -> float:
    """s_z of the first frame, which sizes both first crops (whole pixels under
    ``rules.round_init_context``, as pysot) and which the large-target rule falls back to."""
    s_z, _, _ = crop_sides(w, h, constants)
    return float(round(s_z)) if rules.round_init_context else s_z


def search_side(
    w: float, h: float, step: float, constants: TrackingConstants,
    rules: TrackingRules = MTT_RULES, frame_shape: tuple[int, ...] | None = None,
    initial_context: float = 0.0,
) -> tuple[float, float, bool]:
    """(s_x, scale, widened) of the search crop for a target of size (w, h) whose last step was
    ``step`` frame pixels long: scale converts frame pixels to search-crop pixels, and widened
    says whether s_x is larger than the spec's side.

    The spec's side is s_z * search_size / template_size, which puts the target at template
    scale in the crop. The head reaches about +-80 crop pixels (0.28 s_x frame pixels) from the
    crop centre, which for a 16x12 target is +-18 frame pixels: a faster one leaves the region
    in a frame. ``search_per_step`` widens the side to that many steps when this is larger, up
    to ``max_search_widening`` times the spec's side. The target then appears smaller in the
    crop; the demo weights were trained with the crop's scale off by up to e^0.4 (1.5x), so the
    default bound of 2 stays near what the network has seen.

    ``rules.large_target_area`` above 0: while the target covers more than that fraction of
    the frame (``frame_shape``), s_z is the first frame's (``initial_context``) instead of the
    current size's (TCTrack's ``strict`` rule).
    """
    s_z, spec_side, spec_scale = crop_sides(w, h, constants)
    area = rules.large_target_area
    if (area > 0.0 and frame_shape is not None and initial_context > 0.0
            and w * h > area * frame_shape[0] * frame_shape[1]):
        s_z = initial_context
        spec_side = s_z * constants.search_size / constants.template_size
        spec_scale = constants.template_size / s_z
    wanted = min(constants.search_per_step * float(step),
                 constants.max_search_widening * spec_side)
    if not wanted > spec_side:
        return spec_side, spec_scale, False
    return wanted, constants.search_size / wanted, True


def box_problem(box: tuple[float, float, float, float] | np.ndarray,
                frame_shape: tuple[int, ...]) -> str | None:
    """Why ``box`` (x, y, w, h) cannot start a track in a frame of shape (H, W[, C]), or None.

    A box partly outside the frame is accepted: targets entering the view are legitimate.
    """
    height, width = int(frame_shape[0]), int(frame_shape[1])
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError):
        return f"invalid box {box!r}: expected four numbers x, y, w, h"
    shown = f"{x:g},{y:g},{w:g},{h:g}"
    # NaN passes every comparison below, so finiteness is checked first.
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        return f"invalid box {shown}: needs finite values and positive width/height"
    if w < MIN_BOX_SIDE or h < MIN_BOX_SIDE:
        return f"invalid box {shown}: width and height must be at least {MIN_BOX_SIDE:g} pixel"
    if w > MAX_BOX_FRAMES * width or h > MAX_BOX_FRAMES * height:
        return (f"invalid box {shown}: more than {MAX_BOX_FRAMES:g} times the size of the "
                f"{width}x{height} frame")
    if x >= width or y >= height or x + w <= 0 or y + h <= 0:
        return f"box {shown} lies entirely outside the {width}x{height} frame"
    return None


def frame_problem(frame: object) -> str | None:
    """Why ``frame`` is not an image the tracker reads (HxWx3 BGR, uint8 or float32/float64 in
    0..255), or None. Only its type, dtype and shape: the values are the caller's to check
    (:class:`~mtt_runtime.tracker.Tracker` checks finiteness on the frame mean it needs anyway).
    """
    if not isinstance(frame, np.ndarray):
        return f"frame must be a NumPy array (HxWx3 BGR), got {type(frame).__name__}"
    if frame.dtype not in FRAME_DTYPES:
        return (f"frame dtype {frame.dtype} is not supported: pass uint8, or float32/float64 "
                "with values in 0..255")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.shape[0] == 0 or frame.shape[1] == 0:
        return f"expected an HxWx3 frame (H, W >= 1), got shape {frame.shape}"
    return None


def box_to_center(box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(x, y, w, h) -> (cx, cy, w, h) with cx = x + (w-1)/2 (the pysot init convention)."""
    x, y, w, h = (float(v) for v in box)
    return x + (w - 1.0) / 2.0, y + (h - 1.0) / 2.0, w, h


def center_to_box(cx: float, cy: float, w: float, h: float) -> tuple[float, float, float, float]:
    """(cx, cy, w, h) -> reported box (cx - (w-1)/2, cy - (h-1)/2, w, h).

    The inverse of :func:`box_to_center`, so a tracker that stands still reports its init box
    exactly. (pysot and TCTrack report x = cx - w/2, half a pixel up and left of their own
    init; :func:`pysot_center_to_box` is that rule, for the exports that must match them.)
    """
    return cx - (w - 1.0) / 2.0, cy - (h - 1.0) / 2.0, w, h


def pysot_center_to_box(cx: float, cy: float, w: float,
                        h: float) -> tuple[float, float, float, float]:
    """(cx, cy, w, h) -> (cx - w/2, cy - h/2, w, h), the box pysot and TCTrack report."""
    return cx - w / 2.0, cy - h / 2.0, w, h


def report_box(cx: float, cy: float, w: float, h: float,
               rules: TrackingRules = MTT_RULES) -> tuple[float, float, float, float]:
    """The reported (x, y, w, h) of a centre and size under ``rules.box_origin``."""
    if rules.box_origin == "center_minus_half":
        return pysot_center_to_box(cx, cy, w, h)
    return center_to_box(cx, cy, w, h)


# --------------------------------------------------------------------------------------------
# Crops


def channel_mean(frame: np.ndarray) -> np.ndarray:
    """Per-channel mean (3,) float64 of an HxWx3 frame (the crop's fill value)."""
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 frame, got shape {frame.shape}")
    # cv2.mean accumulates in double and is several times faster than ndarray.mean on big frames.
    return np.asarray(cv2.mean(frame)[:3], dtype=np.float64)


def crop_into(
    frame: np.ndarray,
    center_xy: tuple[float, float],
    side: float,
    out_size: int,
    fill: np.ndarray | tuple[float, float, float],
    out: np.ndarray,
    work: np.ndarray | None = None,
) -> np.ndarray:
    """Write the crop of ``frame`` into ``out`` ((3, out_size, out_size) float32, BGR 0..255).

    Crop pixel u samples frame x = cx + (u - (out_size-1)/2) * side/out_size (same for y), with
    bilinear interpolation; samples outside the frame read ``fill``. ``work`` is an optional
    (out_size, out_size, 3) float32 C-contiguous scratch buffer for the HWC warp result.
    Returns ``out``.
    """
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 frame, got shape {frame.shape}")
    if out.shape != (3, out_size, out_size) or out.dtype != np.float32:
        raise ValueError(
            f"out must be float32 (3, {out_size}, {out_size}), got {out.dtype} {out.shape}"
        )
    cx, cy = float(center_xy[0]), float(center_xy[1])
    side = float(side)
    if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(side) and side > 0.0):
        raise ValueError(f"bad crop centre {center_xy} or side {side}")
    fill_t = tuple(float(v) for v in np.asarray(fill, dtype=np.float64).reshape(3))

    scale = side / out_size
    half = (out_size - 1) / 2.0
    # Affine map crop (u, v) -> frame (x, y): x = scale*u + tx, y = scale*v + ty.
    tx = cx - half * scale
    ty = cy - half * scale

    # Only the frame pixels the bilinear samples can touch are converted to float32: converting
    # a whole HD frame per crop would cost more than the warp. One pixel of margin each side
    # (two on the high side) covers floor(x)+1 and any sub-pixel rounding inside OpenCV; pixels
    # outside the frame are handled by BORDER_CONSTANT exactly as if the whole frame were warped.
    height, width = frame.shape[:2]
    x0 = max(math.floor(tx) - 1, 0)
    y0 = max(math.floor(ty) - 1, 0)
    x1 = min(math.floor(tx + scale * (out_size - 1)) + 3, width)
    y1 = min(math.floor(ty + scale * (out_size - 1)) + 3, height)
    if x0 >= x1 or y0 >= y1:
        # The crop lies entirely outside the frame.
        out[...] = np.asarray(fill_t, dtype=np.float32)[:, None, None]
        return out
    region = frame[y0:y1, x0:x1]
    if region.dtype != np.float32:
        # Warp in float so the fill is exactly the (fractional) mean and the bilinear result is
        # not re-quantised to uint8.
        region = region.astype(np.float32)

    if work is None:
        work = np.empty((out_size, out_size, 3), dtype=np.float32)
    elif work.shape != (out_size, out_size, 3) or work.dtype != np.float32:
        raise ValueError(f"work must be float32 ({out_size}, {out_size}, 3), got {work.shape}")
    matrix = np.array([[scale, 0.0, tx - x0], [0.0, scale, ty - y0]], dtype=np.float64)
    # WARP_INVERSE_MAP: the matrix maps destination (crop) pixels to source (frame) pixels, so
    # it is exactly the map above with no inversion round-off.
    result = cv2.warpAffine(
        region,
        matrix,
        (out_size, out_size),
        dst=work,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=fill_t,
    )
    # HWC -> CHW; copyto into the caller's buffer avoids a second allocation.
    np.copyto(out, result.transpose(2, 0, 1))
    return out


def crop(
    frame: np.ndarray,
    center_xy: tuple[float, float],
    side: float,
    out_size: int,
    fill: np.ndarray | tuple[float, float, float],
) -> np.ndarray:
    """Square crop of ``side`` frame pixels centred on ``center_xy``, resized to out_size.

    Returns float32 CHW (3, out_size, out_size), BGR raw 0..255; crop pixel (out_size-1)/2 is
    the centre; outside-frame pixels are ``fill``. See :func:`crop_into`.
    """
    out = np.empty((3, out_size, out_size), dtype=np.float32)
    return crop_into(frame, center_xy, side, out_size, fill, out)


def crop_with_rules(
    frame: np.ndarray,
    center_xy: tuple[float, float],
    side: float,
    out_size: int,
    fill: np.ndarray,
    out: np.ndarray,
    rules: TrackingRules = MTT_RULES,
) -> np.ndarray:
    """The crop ``rules.crop`` names: the sub-pixel affine crop (:func:`crop_into`), or pysot's
    integer window of ``round(side)`` pixels resized with ``cv2.resize``
    (:func:`~mtt_runtime.subwindow.crop_subwindow_into`, uint8 frames only)."""
    if rules.crop == "subwindow":
        if frame.dtype != np.uint8:
            raise ValueError(f"this model crops uint8 frames as pysot does, got {frame.dtype}")
        return crop_subwindow_into(frame, center_xy, subwindow_side(side), out_size, fill, out)
    return crop_into(frame, center_xy, side, out_size, fill, out)
