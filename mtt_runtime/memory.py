"""The memory: the region of interest of the search feature at the predicted centre, its
descriptor, the push into the memory, and the tau rule that decides whether a frame updates it
(``design/model-spec.md``, "Region of interest", "Update rule").
"""

from __future__ import annotations

import numpy as np

from .constants import TrackingConstants

__all__ = [
    "descriptor",
    "push_memory",
    "roi_window",
    "roi_windows",
    "should_update",
]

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
