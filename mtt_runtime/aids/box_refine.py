"""The network's box refined against the target's first-frame appearance, matched nearby.

On a held target the network's box sits a few pixels off, and its size follows the network's
answer only slowly (``lr``); a correlation tracker places a rigid target to a pixel. Under
``box_refine: 1`` the colour patch of the first frame's box (``first_patch``) is matched by
normalised cross-correlation over its three channels (colour tells a target from a background
of the same grey levels) in a small neighbourhood of each frame's box, at a few sizes around
the box's own; where the best match is strong, the centre moves part of the way to it and
the size takes the matched scale. The neighbourhood is a fraction of the target's size, so the
network still decides which object is the target: a look-alike further off, an occluder or a
turned target gives a weak match, and the network's box stands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .base import Aid, AidState, AidTarget
from .halving import halved, halving_factor
from .peak import parabola_offset

__all__ = ["MIN_PEAK", "STORE_SIDE", "BoxRefine", "FirstPatch", "first_patch", "frame_matches",
           "match_box", "refined_box"]

# The stored patch's longer side: enough detail to be matched at MATCH_SIDE after the target
# doubles, a few kB per target in a snapshot.
STORE_SIDE = 64
# The box's longer side when matched: the correlation's cost is the same for every target.
MATCH_SIDE = 32
# How far the match may lie from the network's box, as a fraction of its size on each side.
SEARCH_MARGIN = 0.2
# Sizes tried, relative to the box's: one step of 3 % a frame follows a steady zoom or approach.
SCALES = (0.97, 1.0, 1.03)
# A weaker best match than this (TM_CCOEFF_NORMED) leaves the network's box as it is.
MIN_PEAK = 0.8
# The centre moves this fraction of the way to the match: the network's answer keeps a say.
CENTER_WEIGHT = 0.5
# A region whose longer side passes this many frame pixels (a target of over 365 px) is first
# shrunk by a power of two (halved, 2 x 2 means), so that the resize's time stays
# bounded. The suites' regions (at most 1.4 x 144 px on real, real-96 and uav-test) and the
# cup clip's are resized at full resolution.
REGION_CAP = 512
# Patches flatter than this (the largest channel's standard deviation) have nothing to match.
MIN_CONTRAST = 1.0
# A lost target is looked for over the whole frame shrunk so that its box's longer side is
# this many pixels (a coarse match: the network places it), the shrunk frame at most
# PROPOSAL_PIXELS (a few milliseconds a frame).
PROPOSAL_SIDE = 16
PROPOSAL_PIXELS = 320 * 240


def first_patch(frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The BGR patch of the box (center, size) in ``frame``, its longer side ``STORE_SIDE``."""
    return _region_patch(frame, center, (float(size[0]), float(size[1])),
                         _scaled_size(size, STORE_SIDE))[0]


def match_box(frame: np.ndarray, center: np.ndarray, size: np.ndarray, patch: np.ndarray
              ) -> tuple[np.ndarray, float, float] | None:
    """(centre, scale, peak) of the best match of ``patch`` near the box (center, size) in
    ``frame``; None where every match is weaker than ``MIN_PEAK`` or there is nothing to match."""
    match = best_match(frame, center, size, patch)
    return None if match is None or not match[2] >= MIN_PEAK else match


def best_match(frame: np.ndarray, center: np.ndarray, size: np.ndarray, patch: np.ndarray
               ) -> tuple[np.ndarray, float, float] | None:
    """(centre, scale, peak) of the best match of ``patch`` near the box (center, size) in
    ``frame``, however weak; None where there is nothing to match (a flat patch or region)."""
    w, h = float(size[0]), float(size[1])
    k = MATCH_SIDE / max(w, h)
    region = (w * (1.0 + 2.0 * SEARCH_MARGIN), h * (1.0 + 2.0 * SEARCH_MARGIN))
    out = _scaled_size(region, MATCH_SIDE * (1.0 + 2.0 * SEARCH_MARGIN))
    near, x0, y0, sx, sy = _region_patch(frame, center, region, out)
    if patch.ndim == 2:  # a grey patch (older snapshots hold one) is matched in grey
        near = cv2.cvtColor(near, cv2.COLOR_BGR2GRAY)
    if _contrast(near) < MIN_CONTRAST:
        return None
    tw, th = max(3, round(w * k)), max(3, round(h * k))
    if tw >= out[0] or th >= out[1]:
        return None
    shrink = patch.shape[1] > tw
    template = cv2.resize(patch, (tw, th),
                          interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    if _contrast(template) < MIN_CONTRAST:
        return None
    cu, cv = (out[0] - 1) / 2.0, (out[1] - 1) / 2.0
    best: tuple[float, float, float, float] | None = None
    for s in SCALES:
        # The region is zoomed about its centre so that a target s times the box's size fills
        # the template exactly: resizing the template instead would round each size to whole
        # pixels, which on a small box makes the steps uneven (0.96 / 1.01 / 1.02 for 15 px).
        zx, zy = tw * sx / (w * s), th * sy / (h * s)
        tx, ty = (1.0 - zx) * cu, (1.0 - zy) * cv
        zoomed = cv2.warpAffine(near, np.array([[zx, 0.0, tx], [0.0, zy, ty]]), out,
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        response = cv2.matchTemplate(zoomed, template, cv2.TM_CCOEFF_NORMED)
        _, peak, _, (px, py) = cv2.minMaxLoc(response)
        fx = px + _peak_offset(response[py, :], px)
        fy = py + _peak_offset(response[:, px], py)
        # The matched window's centre: zoomed pixels -> region pixels -> frame pixels.
        u = (fx + (tw - 1) / 2.0 - tx) / zx
        v = (fy + (th - 1) / 2.0 - ty) / zy
        mx = x0 + (u + 0.5) * sx - 0.5
        my = y0 + (v + 0.5) * sy - 0.5
        if best is None or peak > best[0]:
            best = (float(peak), mx, my, s)
    if best is None or not np.isfinite(best[0]):
        return None
    return np.array([best[1], best[2]]), best[3], best[0]


def frame_matches(frame: np.ndarray, size: np.ndarray, patch: np.ndarray, count: int
                  ) -> list[np.ndarray]:
    """The centres of the ``count`` best matches of ``patch`` at ``size`` over all of
    ``frame``, best first, each at least a box's size from the others; none where there is
    nothing to match. The frame is shrunk so that the box's longer side is ``PROPOSAL_SIDE``
    (or less, so that the shrunk frame holds at most ``PROPOSAL_PIXELS``)."""
    h, w = frame.shape[:2]
    longer = max(float(size[0]), float(size[1]), 1.0)
    k = min(PROPOSAL_SIDE / longer, math.sqrt(PROPOSAL_PIXELS / (w * h)), 1.0)
    tw, th = max(3, round(float(size[0]) * k)), max(3, round(float(size[1]) * k))
    sw, sh = max(1, round(w * k)), max(1, round(h * k))
    if count <= 0 or tw >= sw or th >= sh:
        return []
    small = frame if (sw, sh) == (w, h) else cv2.resize(frame, (sw, sh),
                                                         interpolation=cv2.INTER_AREA)
    if small.dtype != np.uint8:
        small = np.clip(small, 0, 255).astype(np.uint8)
    if patch.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    template = cv2.resize(patch, (tw, th), interpolation=cv2.INTER_AREA)
    if _contrast(template) < MIN_CONTRAST:
        return []
    response = cv2.matchTemplate(small, template, cv2.TM_CCOEFF_NORMED)
    response[~np.isfinite(response)] = -1.0
    out = []
    for _ in range(count):
        _, peak, _, (px, py) = cv2.minMaxLoc(response)
        if peak <= -1.0:
            break
        # The match's centre: shrunk pixels -> frame pixels.
        u, v = px + (tw - 1) / 2.0, py + (th - 1) / 2.0
        out.append(np.array([(u + 0.5) * w / sw - 0.5, (v + 0.5) * h / sh - 0.5]))
        response[max(0, py - th):py + th + 1, max(0, px - tw):px + tw + 1] = -1.0
    return out


def refined_box(frame: np.ndarray, center: np.ndarray, size: np.ndarray, patch: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The box (center, size) moved toward the best strong match of ``patch`` nearby."""
    match = match_box(frame, center, size, patch)
    if match is None:
        return center, size
    matched, scale, _ = match
    return center + CENTER_WEIGHT * (matched - center), size * scale


def _region_patch(frame: np.ndarray, center: np.ndarray, region: tuple[float, float],
                  out_size: tuple[int, int]) -> tuple[np.ndarray, int, int, float, float]:
    """The BGR patch of ``frame`` of side ``region`` (frame pixels) about ``center``, resized to
    ``out_size`` (w, h), edges replicated; with (x0, y0, sx, sy) such that patch pixel u lies at
    frame x = x0 + (u + 0.5) sx - 0.5 (and likewise y)."""
    h, w = frame.shape[:2]
    cx, cy = float(center[0]), float(center[1])
    x0 = math.floor(cx - region[0] / 2.0 + 0.5)
    y0 = math.floor(cy - region[1] / 2.0 + 0.5)
    x1 = max(x0 + 1, math.floor(cx + region[0] / 2.0 + 0.5))
    y1 = max(y0 + 1, math.floor(cy + region[1] / 2.0 + 0.5))
    cut = frame[max(0, y0):max(0, min(h, y1)), max(0, x0):max(0, min(w, x1))]
    if cut.size == 0:  # the whole region off the frame
        cut = np.zeros((y1 - y0, x1 - x0) + frame.shape[2:], frame.dtype)
    elif x0 < 0 or y0 < 0 or x1 > w or y1 > h:
        cut = cv2.copyMakeBorder(cut, max(0, -y0), max(0, y1 - h), max(0, -x0), max(0, x1 - w),
                                 cv2.BORDER_REPLICATE)
    if cut.dtype != np.uint8:
        cut = np.clip(cut, 0, 255).astype(np.uint8)
    span_x, span_y = x1 - x0, y1 - y0
    blocks = halving_factor(cut.shape[1], cut.shape[0], REGION_CAP)
    if blocks > 1:
        # Whole blocks only: the few pixels past the last one are left out of the region.
        cut = halved(cut, blocks)
        span_x, span_y = cut.shape[1] * blocks, cut.shape[0] * blocks
    shrink = cut.shape[1] > out_size[0] and cut.shape[0] > out_size[1]
    small = cv2.resize(np.ascontiguousarray(cut), out_size,
                       interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return small, x0, y0, span_x / out_size[0], span_y / out_size[1]


def _contrast(patch: np.ndarray) -> float:
    """The largest standard deviation of a channel (OpenCV's: a tenth of NumPy's time on a small
    patch)."""
    return float(cv2.meanStdDev(patch)[1].max())


def _scaled_size(size: np.ndarray | tuple[float, float], longer: float) -> tuple[int, int]:
    """(w, h) in whole pixels, at least 4, scaled so that the longer side is ``longer``."""
    k = longer / max(float(size[0]), float(size[1]))
    return max(4, round(float(size[0]) * k)), max(4, round(float(size[1]) * k))


def _peak_offset(line: np.ndarray, i: int) -> float:
    """Sub-pixel offset of the peak at ``i`` of ``line`` (0 at an edge)."""
    if i <= 0 or i >= len(line) - 1:
        return 0.0
    return parabola_offset(float(line[i - 1]), float(line[i]), float(line[i + 1]))


@dataclass(frozen=True, eq=False)
class FirstPatch(AidState):
    """The first frame's box in colour (uint8 BGR, longer side ``STORE_SIDE``; grey in older
    snapshots), which each frame's box is matched against. Never changed."""

    patch: np.ndarray

    def __post_init__(self) -> None:
        self.patch.flags.writeable = False

    def check(self) -> None:
        patch = self.patch
        # BGR, or grey as older snapshots hold it (match_box matches those in grey).
        channels_ok = patch.ndim == 2 or (patch.ndim == 3 and patch.shape[2] == 3)
        if (patch.dtype != np.uint8 or not channels_ok or 0 in patch.shape[:2]
                or max(patch.shape[:2]) > STORE_SIDE):
            raise ValueError(f"patch {patch.dtype} {patch.shape} is not a BGR or grey image of "
                             f"at most {STORE_SIDE} pixels a side")


class BoxRefine(Aid):
    """The aid: the box moves toward a strong match of the first frame's patch nearby. Only
    the first frame has that patch, so a target without it never gets one."""

    name = "box_refine"
    joins_late = False

    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> FirstPatch:
        return FirstPatch(first_patch(frame, center, size))

    def refine(self, state: AidState, frame: np.ndarray, target: AidTarget, center: np.ndarray,
               size: np.ndarray) -> tuple[np.ndarray, np.ndarray, None]:
        assert isinstance(state, FirstPatch)
        center, size = refined_box(frame, center, size, state.patch)
        return center, size, None

    def proposals(self, state: AidState | None, frame: np.ndarray, size: np.ndarray,
                  count: int) -> list[np.ndarray]:
        if state is None:
            return []
        assert isinstance(state, FirstPatch)
        return frame_matches(frame, size, state.patch, count)
