"""OTB-protocol scores of one tracked sequence: precision at 20 px and success AUC.

Conventions (those of the pysot toolkit, so numbers compare with the pysot/TCTrack lineage):

* Boxes are (F, 4) arrays of x, y, w, h in 0-based pixels, row i = frame i.
* Centre of a box: (x + (w-1)/2, y + (h-1)/2), the same formula for prediction and ground truth.
* IoU: the boxes as continuous rectangles [x, x+w) x [y, y+h) (pysot's ``overlap_ratio``, whose
  ``right - left + 1`` on ``x + w - 1`` corners is the same thing).
* Precision at P px: fraction of frames whose centre error is <= P. The precision plot is that
  fraction at each of ``PRECISION_THRESHOLDS`` (0, 1, ..., 50 px); its score is the value at 20.
* Normalised precision: the same on centre errors measured in units of the ground-truth size
  (x difference / gt width, y difference / gt height, then the Euclidean norm: pysot's
  ``convert_bb_to_norm_center``), over ``NORM_PRECISION_THRESHOLDS`` (0, 0.01, ..., 0.5); its
  score is the value at 0.2.
* Success: for each IoU threshold t in ``SUCCESS_THRESHOLDS`` (0, 0.05, ..., 1), the fraction of
  frames whose IoU is > t; the AUC is the mean of those 21 rates. (With ">" at t = 1 no frame
  passes, so a perfect tracker scores 20/21; this is the published convention.)

Frames without usable ground truth (a NaN row: target absent, as UAV123 marks it; or a box
without area) follow one of two protocols (``PROTOCOLS``):

* ``"got10k"`` (the default; the GOT-10k toolkit's UAV123 experiment): such frames are
  *excluded from every score*. The per-frame functions give NaN for them and the score
  functions skip NaN, so the scores do not depend on how a dataset marks absence.
* ``"pysot"`` (pysot's ``OPEBenchmark`` with ``toolkit/utils/statistics.py``): every frame
  counts. Success scores a frame only where the ground truth's width and height are > 0,
  any other frame is a miss (IoU 0); precision scores a frame only where the ground truth's
  centre has x > 0 and y > 0 (a box without area there is scored by its centre), any other
  frame (NaN, or a centre at or left of / above the frame's corner) is a hit (error 0); the
  normalised precision divides by the ground truth's size + 1e-16, with the same rule on the
  divided centre.

A *prediction* that is NaN or has a non-positive size is a tracker failure, not a missing
frame, under both: its centre error is +inf and its IoU is 0, so it counts against the tracker.
"""

from __future__ import annotations

import numpy as np

SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)
PRECISION_PX = 20.0
PRECISION_THRESHOLDS = np.arange(51, dtype=np.float64)
NORM_PRECISION_AT = 0.2
# Written as k/100, not k*0.01: the score's threshold, 20/100, is then exactly 0.2.
NORM_PRECISION_THRESHOLDS = np.arange(51, dtype=np.float64) / 100.0
PROTOCOLS: tuple[str, ...] = ("got10k", "pysot")
# pysot's guard against a zero ground-truth size in the normalised centre.
_PYSOT_EPS = 1e-16


def _boxes(name: str, boxes: np.ndarray | list) -> np.ndarray:
    array = np.asarray(boxes, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f"{name} must have shape (F, 4), got {array.shape}")
    return array


def _pair(pred: np.ndarray | list, gt: np.ndarray | list) -> tuple[np.ndarray, np.ndarray]:
    p, g = _boxes("pred", pred), _boxes("gt", gt)
    if len(p) != len(g):
        raise ValueError(f"pred has {len(p)} boxes but gt has {len(g)}")
    return p, g


def usable_boxes(boxes: np.ndarray) -> np.ndarray:
    """Rows with four finite numbers and a positive width and height."""
    return np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)


def box_centers(boxes: np.ndarray) -> np.ndarray:
    """(F, 2) centres (x + (w-1)/2, y + (h-1)/2) of (F, 4) boxes, the convention scored here."""
    return boxes[:, :2] + (boxes[:, 2:] - 1.0) / 2.0


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")


def _centre_rule(errors: np.ndarray, p: np.ndarray, g_centres: np.ndarray,
                 g: np.ndarray, protocol: str) -> np.ndarray:
    errors[~usable_boxes(p)] = np.inf
    if protocol == "pysot":
        with np.errstate(invalid="ignore"):
            errors[~(g_centres > 0).all(axis=1)] = 0.0  # counted as a hit
    else:
        errors[~usable_boxes(g)] = np.nan
    return errors


def center_errors(pred: np.ndarray | list, gt: np.ndarray | list,
                  protocol: str = "got10k") -> np.ndarray:
    """Euclidean distance (px) between centres per frame; where gt is unusable NaN (got10k) or
    pysot's rule (see the module docstring)."""
    _check_protocol(protocol)
    p, g = _pair(pred, gt)
    with np.errstate(invalid="ignore"):
        errors = np.linalg.norm(box_centers(p) - box_centers(g), axis=1)
    return _centre_rule(errors, p, box_centers(g), g, protocol)


def normalized_center_errors(pred: np.ndarray | list, gt: np.ndarray | list,
                             protocol: str = "got10k") -> np.ndarray:
    """Centre distance in ground-truth sizes per frame: ||((dx / gt_w), (dy / gt_h))||.

    Same conventions as :func:`center_errors` (got10k: NaN where gt is unusable, its size is
    then no unit either); +inf where the prediction is unusable.
    """
    _check_protocol(protocol)
    p, g = _pair(pred, gt)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if protocol == "pysot":  # as pysot computes it: each centre divided, then the distance
            size = g[:, 2:] + _PYSOT_EPS
            g_centres = box_centers(g) / size
            errors = np.linalg.norm(box_centers(p) / size - g_centres, axis=1)
        else:
            g_centres = box_centers(g)
            errors = np.linalg.norm((box_centers(p) - g_centres) / g[:, 2:], axis=1)
    return _centre_rule(errors, p, g_centres, g, protocol)


def ious(pred: np.ndarray | list, gt: np.ndarray | list, protocol: str = "got10k") -> np.ndarray:
    """Intersection over union per frame, in [0, 1]; where gt is unusable NaN (got10k) or 0,
    a miss (pysot)."""
    _check_protocol(protocol)
    p, g = _pair(pred, gt)
    with np.errstate(invalid="ignore", divide="ignore"):
        left = np.maximum(p[:, 0], g[:, 0])
        right = np.minimum(p[:, 0] + p[:, 2], g[:, 0] + g[:, 2])
        top = np.maximum(p[:, 1], g[:, 1])
        bottom = np.minimum(p[:, 1] + p[:, 3], g[:, 1] + g[:, 3])
        inter = np.clip(right - left, 0.0, None) * np.clip(bottom - top, 0.0, None)
        union = p[:, 2] * p[:, 3] + g[:, 2] * g[:, 3] - inter
        result = np.clip(inter / union, 0.0, 1.0)
    result[~usable_boxes(p)] = 0.0
    result[~usable_boxes(g)] = 0.0 if protocol == "pysot" else np.nan
    return result


def precision_at(errors: np.ndarray | list, px: float = PRECISION_PX) -> float:
    """Fraction of scored frames (non-NaN errors) with centre error <= ``px``; NaN if none."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    e = e[~np.isnan(e)]
    return float(np.mean(e <= px)) if e.size else float("nan")


def precision_curve(
    errors: np.ndarray | list, thresholds: np.ndarray | list = PRECISION_THRESHOLDS
) -> np.ndarray:
    """:func:`precision_at` at each threshold (the precision plot); NaN where no frame is scored.

    Pass ``NORM_PRECISION_THRESHOLDS`` with :func:`normalized_center_errors` for the
    normalised precision plot.
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    e = e[~np.isnan(e)]
    t = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    if not e.size:
        return np.full(len(t), np.nan)
    return (e[None, :] <= t[:, None]).mean(axis=1)


def success_curve(overlaps: np.ndarray | list) -> np.ndarray:
    """Success rate at each of ``SUCCESS_THRESHOLDS`` over scored frames (non-NaN IoUs)."""
    o = np.asarray(overlaps, dtype=np.float64).reshape(-1)
    o = o[~np.isnan(o)]
    if not o.size:
        return np.full(len(SUCCESS_THRESHOLDS), np.nan)
    return (o[None, :] > SUCCESS_THRESHOLDS[:, None]).mean(axis=1)


def success_auc(overlaps: np.ndarray | list) -> float:
    """Mean of :func:`success_curve` (the OTB success plot's AUC); NaN if no frame is scored."""
    return float(np.mean(success_curve(overlaps)))


def score_sequence(pred: np.ndarray | list, gt: np.ndarray | list,
                   protocol: str = "got10k") -> dict[str, float | int]:
    """``{"precision": P@20px, "success_auc": S, "frames": F}``, F = frames scored.

    ``pred`` and ``gt`` must have the same number of rows; P and S are NaN when F is 0.
    """
    errors = center_errors(pred, gt, protocol)
    return {
        "precision": precision_at(errors),
        "success_auc": success_auc(ious(pred, gt, protocol)),
        "frames": int(np.count_nonzero(~np.isnan(errors))),
    }
