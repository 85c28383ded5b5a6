"""Torch-free tracking geometry: crops, head decoding, box selection, the region of interest.

Everything here follows ``design/model-spec.md`` ("Conventions", "Geometry", "Region of
interest", "Update rule", "Heads"). Numbers come from :class:`TrackingConstants`, never literals.

Units: "frame pixels" are pixels of the video frame; "crop pixels" are pixels of the 287x287
search crop, with offsets measured from the crop centre pixel (287-1)/2 = 143.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .constants import TrackingConstants

__all__ = [
    "SIZE_EPS",
    "Selection",
    "box_to_center",
    "center_to_box",
    "channel_mean",
    "context_size",
    "crop",
    "crop_into",
    "crop_sides",
    "decode_heads",
    "descriptor",
    "hanning_window",
    "push_memory",
    "roi_window",
    "roi_windows",
    "search_side",
    "select_box",
    "should_update",
    "update_target",
]

# Decoded sides (crop pixels) are clamped to at least this before any ratio: atanh of negative
# loc values can give w = l + r <= 0, and a zero or negative side would turn the size/ratio
# penalty into NaN or inf. A thousandth of a crop pixel is far below any real target, so such
# a cell gets a penalty of (numerically) zero instead of poisoning the argmax.
SIZE_EPS = 1e-3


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


def search_side(
    w: float, h: float, step: float, constants: TrackingConstants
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
    """
    _, spec_side, spec_scale = crop_sides(w, h, constants)
    wanted = min(constants.search_per_step * float(step),
                 constants.max_search_widening * spec_side)
    if not wanted > spec_side:
        return spec_side, spec_scale, False
    return wanted, constants.search_size / wanted, True


def box_to_center(box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(x, y, w, h) -> (cx, cy, w, h) with cx = x + (w-1)/2 (the pysot init convention)."""
    x, y, w, h = (float(v) for v in box)
    return x + (w - 1.0) / 2.0, y + (h - 1.0) / 2.0, w, h


def center_to_box(cx: float, cy: float, w: float, h: float) -> tuple[float, float, float, float]:
    """(cx, cy, w, h) -> reported box (cx - w/2, cy - h/2, w, h).

    Deliberately NOT the inverse of :func:`box_to_center`: pysot initialises with
    cx = x + (w-1)/2 but reports x = cx - w/2, so a round trip moves the box by -0.5 px.
    The spec keeps this asymmetry so results stay comparable with the pysot/TCTrack lineage.
    """
    return cx - w / 2.0, cy - h / 2.0, w, h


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


# --------------------------------------------------------------------------------------------
# Heads: decoding and box selection


def hanning_window(score_size: int) -> np.ndarray:
    """(S, S) float64 outer product of two S-point Hanning windows."""
    hann = np.hanning(score_size)
    return np.outer(hann, hann)


def decode_heads(
    cls: np.ndarray, quality: np.ndarray, loc: np.ndarray, constants: TrackingConstants
) -> tuple[np.ndarray, np.ndarray]:
    """Decode head maps into per-cell scores (N,S,S) and boxes (N,4,S,S), both float64.

    cls (N,2,S,S) logits (background, foreground); quality (N,1,S,S) raw logit; loc (N,4,S,S)
    in channel order (l, r, t, b). score = (softmax(cls)[fg] + quality) / 2. Boxes are
    (x, y, w, h): box-centre offset from the crop centre and size, in crop pixels.

    The graphs emit float32; decoding upcasts once to float64 (121 cells per target, so the
    cost is nil) so atanh near the clip edge and the penalty ratios downstream carry no
    float32 round-off into the argmax.
    """
    cls = np.asarray(cls, dtype=np.float64)
    quality = np.asarray(quality, dtype=np.float64)
    loc = np.asarray(loc, dtype=np.float64)
    if cls.ndim != 4 or cls.shape[1] != 2:
        raise ValueError(f"cls must be (N,2,S,S), got {cls.shape}")
    n, _, s_rows, s_cols = cls.shape
    if quality.shape != (n, 1, s_rows, s_cols) or loc.shape != (n, 4, s_rows, s_cols):
        raise ValueError(
            f"shape mismatch: cls {cls.shape}, quality {quality.shape}, loc {loc.shape}"
        )

    # Two-class softmax foreground = sigmoid(fg - bg), written so exp never overflows.
    d = cls[:, 1] - cls[:, 0]
    e = np.exp(-np.abs(d))
    fg = np.where(d >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))
    score = (fg + quality[:, 0]) / 2.0

    ltrb = np.arctanh(np.clip(loc, -constants.loc_clip, constants.loc_clip)) * constants.loc_scale
    left, right, top, bottom = ltrb[:, 0], ltrb[:, 1], ltrb[:, 2], ltrb[:, 3]
    centre = constants.search_center
    cell_x = constants.head_stride * np.arange(s_cols) + constants.head_offset - centre  # (S,)
    cell_y = constants.head_stride * np.arange(s_rows) + constants.head_offset - centre
    w = left + right
    h = top + bottom
    boxes = np.empty((n, 4, s_rows, s_cols), dtype=np.float64)
    boxes[:, 0] = cell_x[None, None, :] - left + w / 2.0
    boxes[:, 1] = cell_y[None, :, None] - top + h / 2.0
    boxes[:, 2] = w
    boxes[:, 3] = h
    return score, boxes


@dataclass(frozen=True)
class Selection:
    """The selected head cell and what the update rule needs from it.

    dx, dy: box-centre offset from the crop centre, w, h: decoded size (clamped to SIZE_EPS),
    all in crop pixels. confidence is the raw score at the cell (compared against tau).
    """

    row: int
    col: int
    confidence: float
    dx: float
    dy: float
    w: float
    h: float
    lr: float
    penalty: float
    pscore: float


def _sz(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    pad = (a + b) / 2.0
    return np.sqrt((a + pad) * (b + pad))


def _change(r: np.ndarray | float) -> np.ndarray | float:
    return np.maximum(r, 1.0 / r)


def select_box(
    score: np.ndarray,
    boxes: np.ndarray,
    target_wh: tuple[float, float],
    scale_z: float,
    window: np.ndarray,
    constants: TrackingConstants,
) -> Selection:
    """Pick one cell with the pysot-lineage penalty + cosine-window rule (one target).

    score (S,S), boxes (4,S,S) from :func:`decode_heads`; target_wh = (w0, h0) current size in
    frame pixels; scale_z = template_size / s_z; window (S,S) from :func:`hanning_window`.
    Ties in the penalised score go to the first cell in row-major (C) order.
    """
    w0, h0 = float(target_wh[0]), float(target_wh[1])
    scale_z = float(scale_z)
    if not (w0 > 0.0 and h0 > 0.0 and math.isfinite(w0) and math.isfinite(h0)):
        raise ValueError(f"target size must be positive and finite, got {target_wh}")
    if not (scale_z > 0.0 and math.isfinite(scale_z)):
        raise ValueError(f"scale_z must be positive and finite, got {scale_z}")
    score = np.asarray(score, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64)
    if score.ndim != 2 or boxes.shape != (4, *score.shape) or window.shape != score.shape:
        raise ValueError(f"shapes: score {score.shape}, boxes {boxes.shape}, window {window.shape}")

    w = np.maximum(boxes[2], SIZE_EPS)
    h = np.maximum(boxes[3], SIZE_EPS)
    s_c = _change(_sz(w, h) / _sz(w0 * scale_z, h0 * scale_z))
    r_c = _change((w0 / h0) / (w / h))
    # r_c * s_c >= 1, so the exponent is <= 0: the penalty lies in (0, 1] and can only
    # underflow to 0 for absurd sizes, never overflow.
    penalty = np.exp(-(r_c * s_c - 1.0) * constants.penalty_k)
    wi = constants.window_influence
    pscore = penalty * score * (1.0 - wi) + window * wi
    # A NaN in the head maps must not win the argmax (np.argmax treats NaN as the maximum).
    pscore = np.where(np.isfinite(pscore), pscore, -np.inf)
    best = int(np.argmax(pscore))  # first maximum in C order
    row, col = divmod(best, score.shape[1])

    conf = float(score[row, col])
    pen = float(penalty[row, col])
    lr = float(np.clip(pen * conf * constants.lr, 0.0, 1.0))
    dx, dy = float(boxes[0, row, col]), float(boxes[1, row, col])
    bw, bh = float(w[row, col]), float(h[row, col])
    if not all(math.isfinite(v) for v in (lr, dx, dy, bw, bh)):
        # Only reachable if every cell of the head maps is non-finite: keep the target as it is.
        lr, dx, dy, bw, bh = 0.0, 0.0, 0.0, w0 * scale_z, h0 * scale_z
    return Selection(
        row=row,
        col=col,
        confidence=conf,
        dx=dx,
        dy=dy,
        w=bw,
        h=bh,
        lr=lr,
        penalty=pen,
        pscore=float(pscore[row, col]),
    )


def update_target(
    center: tuple[float, float],
    size: tuple[float, float],
    sel: Selection,
    scale_z: float,
    frame_wh: tuple[int, int],
    constants: TrackingConstants,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Apply a selection: returns the new ((cx, cy), (w, h)) in frame pixels, clipped.

    centre += (dx, dy) / scale_z; size = (1 - lr) size + lr (w, h) / scale_z; the centre is
    clipped to [0, W] x [0, H] and each side to [min_size, frame side] (pysot's _bbox_clip;
    if a frame side is below min_size, min_size wins, as in pysot).
    """
    frame_w, frame_h = float(frame_wh[0]), float(frame_wh[1])
    scale_z = float(scale_z)
    if not (scale_z > 0.0 and math.isfinite(scale_z)):
        raise ValueError(f"scale_z must be positive and finite, got {scale_z}")
    cx0, cy0 = float(center[0]), float(center[1])
    w0, h0 = float(size[0]), float(size[1])
    lr = sel.lr
    cx = cx0 + sel.dx / scale_z
    cy = cy0 + sel.dy / scale_z
    w = (1.0 - lr) * w0 + lr * sel.w / scale_z
    h = (1.0 - lr) * h0 + lr * sel.h / scale_z

    # Non-finite candidates fall back to the previous state (then to the frame centre and the
    # minimum size) so a broken frame can never put NaN into the tracker state.
    cx = _finite_or(cx, _finite_or(cx0, frame_w / 2.0))
    cy = _finite_or(cy, _finite_or(cy0, frame_h / 2.0))
    w = _finite_or(w, _finite_or(w0, constants.min_size))
    h = _finite_or(h, _finite_or(h0, constants.min_size))

    cx = min(max(cx, 0.0), frame_w)
    cy = min(max(cy, 0.0), frame_h)
    w = max(constants.min_size, min(w, frame_w))
    h = max(constants.min_size, min(h, frame_h))
    return (cx, cy), (w, h)


def _finite_or(value: float, fallback: float) -> float:
    return value if math.isfinite(value) else fallback


# --------------------------------------------------------------------------------------------
# Region of interest and the tau rule


def roi_windows(
    features: np.ndarray, centers: np.ndarray, constants: TrackingConstants
) -> np.ndarray:
    """Bilinear roi_size x roi_size windows (N,C,R,R) of features (N,C,Fh,Fw) around centres.

    centers (N,2) are (cx, cy) in search-crop pixels. Sample (row j, col i) is at feature
    coordinate ((cx - offset)/stride - (R-1)/2 + i, (cy - offset)/stride - (R-1)/2 + j);
    neighbours outside the map count as zero (torch grid_sample, align_corners=True,
    padding_mode='zeros', on pixel coordinates).
    """
    features = np.asarray(features)
    centers = np.asarray(centers, dtype=np.float64)
    if features.ndim != 4:
        raise ValueError(f"features must be (N,C,Fh,Fw), got {features.shape}")
    n, _, fh, fw = features.shape
    if centers.shape != (n, 2):
        raise ValueError(f"centers must be ({n}, 2), got {centers.shape}")
    if not np.all(np.isfinite(centers)):
        raise ValueError("roi centres must be finite")
    r = constants.roi_size
    steps = np.arange(r, dtype=np.float64) - (r - 1) / 2.0
    stride, offset = float(constants.feature_stride), float(constants.feature_offset)
    fx = (centers[:, 0:1] - offset) / stride + steps  # (N, R): column coordinates
    fy = (centers[:, 1:2] - offset) / stride + steps  # (N, R): row coordinates

    def axis(coord: np.ndarray, size: int) -> tuple[np.ndarray, ...]:
        # Integer neighbours, their weights, and zero weight where a neighbour is off the map;
        # indices are clamped only so the gather stays in bounds (their weight is already 0).
        lo = np.floor(coord)
        frac = coord - lo
        lo = lo.astype(np.int64)
        hi = lo + 1
        w_lo = np.where((lo >= 0) & (lo < size), 1.0 - frac, 0.0)
        w_hi = np.where((hi >= 0) & (hi < size), frac, 0.0)
        return np.clip(lo, 0, size - 1), np.clip(hi, 0, size - 1), w_lo, w_hi

    x_lo, x_hi, wx_lo, wx_hi = axis(fx, fw)
    y_lo, y_hi, wy_lo, wy_hi = axis(fy, fh)
    batch = np.arange(n)[:, None, None]
    dtype = features.dtype if np.issubdtype(features.dtype, np.floating) else np.float32

    def gather(yi: np.ndarray, xi: np.ndarray) -> np.ndarray:
        # Advanced indices split by the channel slice: result is (N, R, R, C).
        return features[batch, :, yi[:, :, None], xi[:, None, :]]

    def weight(wy: np.ndarray, wx: np.ndarray) -> np.ndarray:
        return (wy[:, :, None] * wx[:, None, :]).astype(dtype)[..., None]  # (N, R, R, 1)

    # At an integer coordinate the weights are exactly (1, 0, 0, 0), so the result equals the
    # feature slice bit for bit.
    out = gather(y_lo, x_lo) * weight(wy_lo, wx_lo)
    out += gather(y_lo, x_hi) * weight(wy_lo, wx_hi)
    out += gather(y_hi, x_lo) * weight(wy_hi, wx_lo)
    out += gather(y_hi, x_hi) * weight(wy_hi, wx_hi)
    return np.ascontiguousarray(out.transpose(0, 3, 1, 2))


def roi_window(
    feature: np.ndarray, center_crop_xy: tuple[float, float], constants: TrackingConstants
) -> np.ndarray:
    """Single-target :func:`roi_windows`: feature (C,F,F) -> (C,R,R)."""
    feature = np.asarray(feature)
    if feature.ndim != 3:
        raise ValueError(f"feature must be (C,Fh,Fw), got {feature.shape}")
    centers = np.asarray(center_crop_xy, dtype=np.float64).reshape(1, 2)
    return roi_windows(feature[None], centers, constants)[0]


def descriptor(window: np.ndarray) -> np.ndarray:
    """Global average pool over the last two axes: (N,C,R,R) -> (N,C) (also (C,R,R) -> (C,))."""
    window = np.asarray(window)
    dtype = window.dtype if np.issubdtype(window.dtype, np.floating) else np.float32
    # Accumulate in float64 so the descriptor does not depend on summation order.
    return window.mean(axis=(-2, -1), dtype=np.float64).astype(dtype)


def push_memory(memory: np.ndarray, new: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Rows where ``mask`` is True drop memory[:, 0] and append ``new``; others are unchanged.

    memory (N,M,C), new (N,C), mask (N,) bool. Returns a new array; the input is not modified.
    """
    memory = np.asarray(memory)
    new = np.asarray(new)
    mask = np.asarray(mask, dtype=bool)
    if memory.ndim != 3:
        raise ValueError(f"memory must be (N,M,C), got {memory.shape}")
    n, _, c = memory.shape
    if new.shape != (n, c) or mask.shape != (n,):
        raise ValueError(f"shapes: memory {memory.shape}, new {new.shape}, mask {mask.shape}")
    out = memory.copy()
    out[mask, :-1] = memory[mask, 1:]
    out[mask, -1] = new[mask]
    return out


def should_update(confidence: float | np.ndarray, tau: float) -> bool | np.ndarray:
    """The tau rule: update only when confidence > tau (strictly; NaN never updates).

    A scalar gives a bool; an array of per-target confidences gives a bool mask.
    """
    if np.ndim(confidence) == 0:
        return bool(float(confidence) > tau)
    return np.asarray(confidence) > tau
