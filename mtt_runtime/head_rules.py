"""From head maps to a box under a manifest's tracking rules (:mod:`tracking_rules`).

The same steps as ``heads.decode_heads`` / ``select_box`` / ``center_to_box`` and the search
side of ``crop_sides``, with each variant the rules name: score weights, the loc clip, the floor
on decoded sides, pysot's ratio epsilons, the size-rate clip, the large-target context and the
rounded first context. With the default rules every function here returns what its geometry
counterpart returns, so a tracker that calls these instead tracks MT-Track exactly as today.
"""

from __future__ import annotations

import math

import numpy as np

from .constants import TrackingConstants
from .crop import center_to_box, context_size, pysot_center_to_box
from .heads import Selection
from .tracking_rules import TrackingRules


def cell_scores(cls: np.ndarray, quality: np.ndarray, rules: TrackingRules) -> np.ndarray:
    """(N,S,S) float64: ``(w_cls * softmax(cls)[fg] + w_quality * quality) / 2``."""
    cls = np.asarray(cls, dtype=np.float64)
    quality = np.asarray(quality, dtype=np.float64)
    # Two-class softmax foreground = sigmoid(fg - bg), written so exp never overflows.
    d = cls[:, 1] - cls[:, 0]
    e = np.exp(-np.abs(d))
    fg = np.where(d >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))
    w_cls, w_quality = rules.score_weights
    if (w_cls, w_quality) == (1.0, 1.0):
        return (fg + quality[:, 0]) / 2.0  # heads.decode_heads's exact arithmetic
    return (w_cls * fg + w_quality * quality[:, 0]) / 2.0


def clip_loc(loc: np.ndarray, constants: TrackingConstants, rules: TrackingRules) -> np.ndarray:
    """loc before atanh: clipped to +-loc_clip, or (pysot's ``dcon``) only values at or beyond
    +-1 replaced by +-loc_clip."""
    loc = np.asarray(loc, dtype=np.float64)
    c = constants.loc_clip
    if rules.loc_clip == "clip":
        return np.clip(loc, -c, c)
    return np.where(loc <= -1.0, -c, np.where(loc >= 1.0, c, loc))


def decode_boxes(loc: np.ndarray, constants: TrackingConstants,
                 rules: TrackingRules) -> np.ndarray:
    """(N,4,S,S) float64 boxes (x, y, w, h): centre offset from the crop centre and raw size,
    crop pixels (the floor on sides is applied at selection, as ``select_box`` does)."""
    ltrb = np.arctanh(clip_loc(loc, constants, rules)) * constants.loc_scale
    left, right, top, bottom = ltrb[:, 0], ltrb[:, 1], ltrb[:, 2], ltrb[:, 3]
    n, _, s_rows, s_cols = ltrb.shape
    centre = constants.search_center
    cell_x = constants.head_stride * np.arange(s_cols) + constants.head_offset - centre
    cell_y = constants.head_stride * np.arange(s_rows) + constants.head_offset - centre
    w = left + right
    h = top + bottom
    boxes = np.empty((n, 4, s_rows, s_cols), dtype=np.float64)
    boxes[:, 0] = cell_x[None, None, :] - left + w / 2.0
    boxes[:, 1] = cell_y[None, :, None] - top + h / 2.0
    boxes[:, 2] = w
    boxes[:, 3] = h
    return boxes


def select_cell(
    score: np.ndarray,
    boxes: np.ndarray,
    target_wh: tuple[float, float],
    scale_z: float,
    window: np.ndarray,
    constants: TrackingConstants,
    rules: TrackingRules,
) -> Selection:
    """One target's cell by the penalty + window rule, as ``heads.select_box`` with rules."""
    w0, h0 = float(target_wh[0]), float(target_wh[1])
    score = np.asarray(score, dtype=np.float64)
    eps = rules.ratio_eps
    w = np.maximum(boxes[2], rules.min_decoded_side)
    h = np.maximum(boxes[3], rules.min_decoded_side)

    def change(r: np.ndarray) -> np.ndarray:
        return np.maximum(r, 1.0 / (r + eps))

    def sz(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
        pad = (a + b) / 2.0
        return np.sqrt((a + pad) * (b + pad))

    s_c = change(sz(w, h) / sz(w0 * scale_z, h0 * scale_z))
    r_c = change((w0 / (h0 + eps)) / (w / (h + eps)))
    penalty = np.exp(-(r_c * s_c - 1.0) * constants.penalty_k)
    wi = constants.window_influence
    pscore = penalty * score * (1.0 - wi) + window * wi
    pscore = np.where(np.isfinite(pscore), pscore, -np.inf)  # NaN never wins the argmax
    best = int(np.argmax(pscore))
    row, col = divmod(best, score.shape[1])
    conf, pen = float(score[row, col]), float(penalty[row, col])
    lr = pen * conf * constants.lr
    if rules.lr_clip:
        lr = float(np.clip(lr, 0.0, 1.0))
    dx, dy = float(boxes[0, row, col]), float(boxes[1, row, col])
    bw, bh = float(w[row, col]), float(h[row, col])
    if not all(math.isfinite(v) for v in (lr, dx, dy, bw, bh)):
        lr, dx, dy, bw, bh = 0.0, 0.0, 0.0, w0 * scale_z, h0 * scale_z  # keep the target
    return Selection(row, col, conf, dx, dy, bw, bh, lr, pen, float(pscore[row, col]))


def first_context(w: float, h: float, constants: TrackingConstants,
                  rules: TrackingRules) -> float:
    """s_z of the first frame (whole pixels under ``round_init_context``); it sizes both first
    crops and is what the large-target rule falls back to."""
    s_z = context_size(w, h, constants.context_amount)
    return float(round(s_z)) if rules.round_init_context else s_z


def search_context(size: tuple[float, float], frame_shape: tuple[int, ...], initial: float,
                   constants: TrackingConstants, rules: TrackingRules) -> float:
    """s_z of a tracking frame: the current size's, or the first frame's (``initial``) while the
    target covers more than ``large_target_area`` of the frame."""
    w, h = float(size[0]), float(size[1])
    area = rules.large_target_area
    if area > 0.0 and w * h > area * frame_shape[0] * frame_shape[1]:
        return initial
    return context_size(w, h, constants.context_amount)


def report_box(cx: float, cy: float, w: float, h: float,
               rules: TrackingRules) -> tuple[float, float, float, float]:
    """The reported (x, y, w, h) of a centre and size (``box_origin``)."""
    if rules.box_origin == "inverse_of_init":
        return center_to_box(cx, cy, w, h)
    if rules.box_origin == "center_minus_half":
        return pysot_center_to_box(cx, cy, w, h)
    raise ValueError(f"unknown box origin {rules.box_origin!r}")  # validated at load
