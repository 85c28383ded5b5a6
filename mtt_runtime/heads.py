"""The heads' answer: per-cell scores and boxes, the penalty + window selection of one cell,
and the new centre and size (``design/model-spec.md``, "Heads", "Update rule").

Offsets and sizes of a selection are in search-crop pixels; the update turns them into frame
pixels with the crop's scale. Where architectures differ (the score's weights, the loc clip, the
floor on decoded sides, pysot's ratio epsilons, the size-rate clip) the manifest's tracking rules
(:class:`TrackingRules`) say which variant runs; the defaults are MT-Track's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constants import TrackingConstants
from .tracking_rules import MTT_RULES, TrackingRules

__all__ = [
    "MTT_RULES",
    "SIZE_EPS",
    "Selection",
    "clip_loc",
    "decode_heads",
    "hanning_window",
    "select_box",
    "update_target",
]

# Decoded sides (crop pixels) are clamped to at least this before any ratio: atanh of negative
# loc values can give w = l + r <= 0, and a zero or negative side would turn the size/ratio
# penalty into NaN or inf. A thousandth of a crop pixel is far below any real target, so such
# a cell gets a penalty of (numerically) zero instead of poisoning the argmax.
SIZE_EPS = MTT_RULES.min_decoded_side

# --------------------------------------------------------------------------------------------
# Heads: decoding and box selection


def hanning_window(score_size: int) -> np.ndarray:
    """(S, S) float64 outer product of two S-point Hanning windows."""
    hann = np.hanning(score_size)
    return np.outer(hann, hann)


def decode_heads(
    cls: np.ndarray, quality: np.ndarray, loc: np.ndarray, constants: TrackingConstants,
    rules: TrackingRules = MTT_RULES,
) -> tuple[np.ndarray, np.ndarray]:
    """Decode head maps into per-cell scores (N,S,S) and boxes (N,4,S,S), both float64.

    cls (N,2,S,S) logits (background, foreground); quality (N,1,S,S) raw logit; loc (N,4,S,S)
    in channel order (l, r, t, b). score = (w_cls softmax(cls)[fg] + w_quality quality) / 2
    (``rules.score_weights``, 1 and 1 for MT-Track). Boxes are (x, y, w, h): box-centre offset
    from the crop centre and size, in crop pixels (the floor on sides is applied at selection).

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
    w_cls, w_quality = rules.score_weights  # 1.0 * x is x exactly: MT-Track's arithmetic
    score = (w_cls * fg + w_quality * quality[:, 0]) / 2.0

    ltrb = np.arctanh(clip_loc(loc, constants, rules)) * constants.loc_scale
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


def clip_loc(loc: np.ndarray, constants: TrackingConstants,
             rules: TrackingRules = MTT_RULES) -> np.ndarray:
    """loc before atanh: clipped to +-loc_clip, or (pysot's ``dcon``, ``rules.loc_clip``
    ``"outside_unit"``) only values at or beyond +-1 replaced by +-loc_clip."""
    loc = np.asarray(loc, dtype=np.float64)
    c = constants.loc_clip
    if rules.loc_clip == "clip":
        return np.clip(loc, -c, c)
    return np.where(loc <= -1.0, -c, np.where(loc >= 1.0, c, loc))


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


def select_box(
    score: np.ndarray,
    boxes: np.ndarray,
    target_wh: tuple[float, float],
    scale_z: float,
    window: np.ndarray,
    constants: TrackingConstants,
    rules: TrackingRules = MTT_RULES,
) -> Selection:
    """Pick one cell with the pysot-lineage penalty + cosine-window rule (one target).

    score (S,S), boxes (4,S,S) from :func:`decode_heads`; target_wh = (w0, h0) current size in
    frame pixels; scale_z = template_size / s_z; window (S,S) from :func:`hanning_window`.
    Ties in the penalised score go to the first cell in row-major (C) order. ``rules``: the
    floor on decoded sides, pysot's ratio epsilon, whether the size rate is clipped to [0, 1].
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

    eps = rules.ratio_eps

    def change(r: np.ndarray) -> np.ndarray:
        return np.maximum(r, 1.0 / (r + eps))

    w = np.maximum(boxes[2], rules.min_decoded_side)
    h = np.maximum(boxes[3], rules.min_decoded_side)
    s_c = change(_sz(w, h) / _sz(w0 * scale_z, h0 * scale_z))
    r_c = change((w0 / (h0 + eps)) / (w / (h + eps)))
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
    lr = pen * conf * constants.lr
    # TCTrack does not clip: its raw quality logit can take the rate outside [0, 1].
    lr = float(np.clip(lr, 0.0, 1.0)) if rules.lr_clip else float(lr)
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

    return clip_box((cx, cy), (w, h), frame_wh, constants.min_size)


def clip_box(center: tuple[float, float], size: tuple[float, float], frame_wh: tuple[int, int],
             min_size: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The centre clipped to [0, W] x [0, H], each side to [min_size, frame side]."""
    frame_w, frame_h = float(frame_wh[0]), float(frame_wh[1])
    cx = min(max(float(center[0]), 0.0), frame_w)
    cy = min(max(float(center[1]), 0.0), frame_h)
    w = max(min_size, min(float(size[0]), frame_w))
    h = max(min_size, min(float(size[1]), frame_h))
    return (cx, cy), (w, h)


def _finite_or(value: float, fallback: float) -> float:
    return value if math.isfinite(value) else fallback
