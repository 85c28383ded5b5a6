"""The target's own step from one frame to the next: the flow of the points in its box that move
unlike the background.

A box that holds more ground than target (a thin animal, a small object over busy texture)
lets the network and the correlation filter follow the ground as the camera moves. The points
of the box that the background's motion (``background.background_motion``) does not explain
are the target's: where enough of them agree on one step, that step says where the target
went, whatever the box's appearance says. A target that moves with the ground gives no such
points, and no step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .background import grey_uint8
from .base import MAX_PIXELS, Aid, AidState, AidTarget, check_array_names, check_pixel_pair
from .halving import halved, halving_factor

__all__ = ["CONTINUED_SHARE", "FLOW_LEAN", "FLOW_TOLERANCE", "STEP_CHANGE", "STEP_SHARE",
           "FlowPatch", "FlowTrack", "TargetFlow", "consistent_step", "continued_share",
           "flow_patch", "next_track", "own_step", "placed_center", "tracked_step"]

# Points on a GRID x GRID lattice inside the box.
GRID = 8
# Lucas-Kanade on a small window and a pyramid of three levels (two above the frame's): the
# search starts where the background's motion puts each point, so only the target's own step
# is left to find.
LK_WINDOW = 9
LK_LEVELS = 2
# A point tracked forward and back that returns further than this (pixels) is not trusted.
MAX_ROUND_TRIP = 0.5
# A point the background's motion misses by more than this (pixels) moves on its own.
FOREGROUND_SHIFT = 0.5
# The target's step is the one most of those points share, within MODE_RADIUS pixels: a rigid
# target's points agree to a tenth of a pixel, while points on its outline, half on the ground,
# do not and would bias a median. At least MIN_POINTS must share it.
MODE_RADIUS = 0.3
MIN_POINTS = 6
# A box narrower than this (pixels) holds too few points more than a window apart: their steps
# all measure one patch, mostly ground.
MIN_SIDE = 16
# Each frame keeps a window about the box, this many times its size plus a margin (pixels)
# either way, which the next frame's flow is measured in: the ground's and the target's step
# stay inside it, and no whole frame is kept.
WINDOW_SCALE = 3.0
WINDOW_MARGIN = 16
# A window whose longer side (cut at the frame's edges) passes this many pixels is kept shrunk
# by a power of two (halved, 2 x 2 means) to at most this side, and its points are followed
# at that resolution: a huge target's state and flow stay bounded. The suites' targets (at most
# 144 px on real, real-96 and uav-test, windows under 470 px) and every window of a frame of
# at most 640 px a side stay at full resolution.
WINDOW_CAP = 640
# A measured step counts only where it lies within STEP_CHANGE pixels plus STEP_SHARE of the
# last counted step's length of it: an occluder that crosses the box, or a look-alike, moves
# otherwise, while a target's own motion changes little from frame to frame.
STEP_CHANGE = 0.5
STEP_SHARE = 0.1
# The box moves to the flow's track of the target where the two lie more than this fraction
# of the target's size apart. Each frame the track leans this share of the way to the box.
FLOW_TOLERANCE = 0.05
FLOW_LEAN = 0.05

# Where the presence rule asks whether a box continues the last one (``TargetFlow.continues``),
# the last box's GRID x GRID points are followed into the frame on a wider window and pyramid
# (no ground motion to start from), trusted within CONTINUITY_ROUND_TRIP pixels, and the box
# continues where at least CONTINUED_SHARE of them land in it. On real-lt-val the target's
# refused boxes keep a median 0.88 of them, the absent target's 0.18 (weights/README.md,
# "Presence").
CONTINUITY_WINDOW = 15
CONTINUITY_LEVELS = 3
CONTINUITY_ROUND_TRIP = 1.0
CONTINUED_SHARE = 0.7


@dataclass(frozen=True)
class FlowPatch:
    """The grey window of one frame about a target that the next frame's flow starts from."""

    gray: np.ndarray  # (h, w) uint8
    origin: tuple[int, int]  # its top-left corner in frame pixels (x, y)
    # Frame pixels per window pixel on either axis, a power of two: the window covers
    # (shrink w, shrink h) frame pixels, each of its pixels the mean of a shrink x shrink block.
    shrink: int = 1


@dataclass(frozen=True, eq=False)
class FlowTrack(AidState):
    """What one target's flow on the next frame starts from (read-only, so copies may share
    it). Its arrays: the window's ``gray`` and ``origin``, and ``step`` and ``center`` where
    measured; ``shrink`` where the window is shrunk)."""

    patch: FlowPatch  # the last frame's grey window about the target
    # The target's own step (beyond the ground's, frame pixels) last measured and counted,
    # which the next one must continue (None before any).
    step: np.ndarray | None = None
    # Where the flow placed the target on the last frame, which the next frame's points are
    # laid about (None where it counted no step: they are laid about the box).
    center: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"gray": self.patch.gray, "origin": np.array(self.patch.origin, dtype=np.int64)}
        if self.patch.shrink != 1:
            out["shrink"] = np.array(self.patch.shrink, dtype=np.int64)
        out.update({k: v for k, v in (("step", self.step), ("center", self.center))
                    if v is not None})
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> FlowTrack:
        check_array_names(arrays, ("gray", "origin"), ("step", "center", "shrink"))
        gray, origin = arrays["gray"], arrays["origin"]
        # Any size: a window larger than WINDOW_CAP, cut unshrunk, still tracks.
        if gray.dtype != np.uint8 or gray.ndim != 2 or 0 in gray.shape:
            raise ValueError(f"gray {gray.dtype} {gray.shape} is not a grey image")
        shrink = arrays.get("shrink", np.array(1))
        if (shrink.dtype.kind not in "iu" or shrink.shape != () or not 1 <= shrink <= MAX_PIXELS
                or int(shrink) & (int(shrink) - 1)):
            raise ValueError(f"shrink {shrink!r} is not a power of two")
        if (origin.dtype.kind not in "iu" or origin.shape != (2,) or (origin < 0).any()
                or origin.max() > MAX_PIXELS):
            raise ValueError(f"origin {origin!r} is not a corner in the frame")
        # The step and track are pixel pairs like a target's geometry, where measured.
        for name in ("step", "center"):
            if name in arrays:
                check_pixel_pair(name, arrays[name])
        return cls(FlowPatch(gray, (int(origin[0]), int(origin[1])), int(shrink)),
                   arrays.get("step"), arrays.get("center"))


class TargetFlow(Aid):
    """The aid: where the box strays from the flow's track of the target's own points, it
    moves to the track; the track then takes the final box's window."""

    name = "target_flow"
    uses_motion = True

    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> FlowTrack:
        return next_track(frame, center, size, None, None, None)

    def refine(self, state: AidState, frame: np.ndarray, target: AidTarget, center: np.ndarray,
               size: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray | None, ...]]:
        assert isinstance(state, FlowTrack)
        if target.motion is None:
            return center, size, (None, None, target.gray)
        tracked, step = tracked_step(state, frame, target.center, target.size, target.motion,
                                     target.gray)
        if tracked is not None:
            center = placed_center(center, tracked, size)
        return center, size, (tracked, step, target.gray)

    def resume(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
               size: np.ndarray) -> FlowTrack:
        # The last own step and track belong to a motion long over: start afresh.
        return self.start(frame, center, size)

    def continues(self, state: AidState | None, frame: np.ndarray, last_center: np.ndarray,
                  last_size: np.ndarray, center: np.ndarray, size: np.ndarray) -> bool | None:
        if state is None:
            return None
        assert isinstance(state, FlowTrack)
        share = continued_share(state.patch, frame, last_center, last_size, center, size)
        return share >= CONTINUED_SHARE

    def learn(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
              size: np.ndarray, note: tuple[np.ndarray | None, ...] | None) -> FlowTrack:
        assert state is None or isinstance(state, FlowTrack)
        tracked, step, gray = note if note is not None else (None, None, None)
        return next_track(frame, center, size, state, tracked, step, gray)


def tracked_step(track: FlowTrack, frame: np.ndarray, box_center: np.ndarray,
                 size: Sequence[float], motion: np.ndarray, gray: np.ndarray | None = None
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(where the flow's track of the target lies in ``frame``, the own step counted), or
    (None, None) where no step counts; ``box_center`` is the target's last box centre, used
    where the track has none; ``gray``: the frame in grey, where already converted."""
    anchor = box_center if track.center is None else track.center
    step = own_step(track.patch, frame, anchor, size, motion, track.step, gray)
    if step is None or not consistent_step(step, track.step):
        return None, None
    return motion[:, :2] @ anchor + motion[:, 2] + step, step


def placed_center(center: np.ndarray, tracked: np.ndarray, size: Sequence[float]
                  ) -> np.ndarray:
    """``center``, or the track's centre where the two lie more than ``FLOW_TOLERANCE`` of the
    target's size (the square root of its area) apart."""
    scale = math.sqrt(max(float(size[0]) * float(size[1]), 1.0))
    return tracked if float(np.hypot(*(tracked - center))) > FLOW_TOLERANCE * scale else center


def next_track(frame: np.ndarray, center: np.ndarray, size: Sequence[float],
               last: FlowTrack | None, tracked: np.ndarray | None,
               step: np.ndarray | None, gray: np.ndarray | None = None) -> FlowTrack:
    """The track the next frame starts from, after this frame placed the box at ``center``:
    the counted ``step`` (else ``last``'s), and the ``tracked`` centre leant ``FLOW_LEAN`` of
    the way to the box (so the box's finer placement corrects the track's small errors while
    a box that drifts off faster leaves it behind); the window is cut about that centre (from
    ``gray``, the frame in grey, where already converted)."""
    if tracked is not None:
        tracked = tracked + FLOW_LEAN * (np.asarray(center, np.float64) - tracked)
    kept = step if step is not None else (None if last is None else last.step)
    return FlowTrack(flow_patch(frame, center if tracked is None else tracked, size, gray), kept,
                     tracked)


def flow_patch(frame: np.ndarray, center: Sequence[float], size: Sequence[float],
               gray: np.ndarray | None = None) -> FlowPatch:
    """The :class:`FlowPatch` of an HxWx3 BGR ``frame`` (uint8, or float in 0..255) about a
    target: ``WINDOW_SCALE`` times its size plus ``WINDOW_MARGIN`` either way, cut at the
    frame's edges, shrunk where its longer side passes ``WINDOW_CAP``; ``gray`` is the frame in
    grey where already converted (the same pixels)."""
    h, w = frame.shape[:2]
    reach = WINDOW_SCALE * max(float(size[0]), float(size[1])) / 2.0 + WINDOW_MARGIN
    x0 = min(max(0, math.floor(float(center[0]) - reach)), w - 1)
    y0 = min(max(0, math.floor(float(center[1]) - reach)), h - 1)
    x1 = max(min(w, math.ceil(float(center[0]) + reach) + 1), x0 + 1)
    y1 = max(min(h, math.ceil(float(center[1]) + reach) + 1), y0 + 1)
    shrink = halving_factor(x1 - x0, y1 - y0, WINDOW_CAP)
    window = _window(frame, gray, (x0, y0), ((x1 - x0) // shrink, (y1 - y0) // shrink), shrink)
    if window.base is not None:
        window = window.copy()  # a view would keep the whole frame's grey alive in the state
    return FlowPatch(window, (x0, y0), shrink)


def _window(frame: np.ndarray, gray: np.ndarray | None, origin: tuple[int, int],
            kept: tuple[int, int], shrink: int) -> np.ndarray:
    """The grey window (kept w, kept h) at ``origin``, each pixel the mean of a ``shrink``
    block of ``frame`` (``gray``: the frame in grey where already converted)."""
    x0, y0 = origin
    rows, cols = slice(y0, y0 + kept[1] * shrink), slice(x0, x0 + kept[0] * shrink)
    window = grey_uint8(frame[rows, cols]) if gray is None else gray[rows, cols]
    return np.ascontiguousarray(window) if shrink == 1 else halved(window, shrink)


def own_step(previous: FlowPatch, frame: np.ndarray, center: Sequence[float],
             size: Sequence[float], motion: np.ndarray,
             expected_step: np.ndarray | None = None, gray: np.ndarray | None = None
             ) -> np.ndarray | None:
    """The step of the target at ``center`` (box ``size``) of the frame ``previous`` was cut
    from into ``frame`` (BGR), less the step the background's 2x3 ``motion`` gives its centre:
    the step most of the box's points that move unlike the background share; None where too
    few do or the box is too small. The points' search starts at the background's step plus
    ``expected_step`` (the target's last own step; zero when None). ``gray`` is ``frame`` in
    grey where already converted."""
    bw, bh = float(size[0]), float(size[1])
    ph, pw = previous.gray.shape
    x0, y0 = previous.origin
    k = previous.shrink
    if min(bw, bh) < MIN_SIDE or min(pw, ph) < 2 * LK_WINDOW:
        return None
    if x0 + pw * k > frame.shape[1] or y0 + ph * k > frame.shape[0]:
        return None  # a frame of another size than the one the window was cut from
    grid = _box_grid(center, size)
    with_ground = grid @ motion[:, :2].T + motion[:, 2]
    lead = np.zeros(2) if expected_step is None else np.asarray(expected_step, np.float64)
    origin = np.array([x0, y0], dtype=np.float64)
    # Window pixel u covers frame pixels k u .. k u + k - 1: its centre is k u + (k - 1) / 2.
    centre_of_first = origin if k == 1 else origin + (k - 1) / 2.0
    start = _in_window(grid, centre_of_first, k).astype(np.float32).reshape(-1, 1, 2)
    guess = _in_window(with_ground + lead, centre_of_first, k).astype(np.float32).reshape(
        -1, 1, 2)
    after = _window(frame, gray, (x0, y0), (pw, ph), k)
    moved, followed = _followed(previous.gray, after, start, guess, LK_WINDOW, LK_LEVELS,
                                MAX_ROUND_TRIP)
    start = start.reshape(-1, 2)
    inside = ((start >= 0) & (start < [pw, ph])).all(axis=1)
    good = inside & followed
    # Each point's step beyond the one the background gives it (frame pixels); the shift and
    # the agreement are judged in window pixels, the flow's own precision.
    placed = moved + origin if k == 1 else moved.astype(np.float64) * k + centre_of_first
    beyond = placed - with_ground
    own = good & (np.linalg.norm(beyond, axis=1) > FOREGROUND_SHIFT * k)
    if own.sum() < MIN_POINTS:
        return None
    steps = beyond[own]
    near = np.linalg.norm(steps[:, None] - steps[None], axis=2) <= MODE_RADIUS * k
    support = near.sum(axis=1)
    best = int(np.argmax(support))
    if support[best] < MIN_POINTS:
        return None
    return steps[near[best]].mean(axis=0).astype(np.float64)


def continued_share(previous: FlowPatch, frame: np.ndarray, last_center: Sequence[float],
                    last_size: Sequence[float], center: Sequence[float], size: Sequence[float]
                    ) -> float:
    """The share of the box (last_center, last_size)'s GRID x GRID points in the frame
    ``previous`` was cut from that Lucas-Kanade follows forward and back into ``frame`` (BGR)
    and that land inside the box (center, size); 0 for a frame of another size."""
    ph, pw = previous.gray.shape
    x0, y0 = previous.origin
    k = previous.shrink
    if x0 + pw * k > frame.shape[1] or y0 + ph * k > frame.shape[0]:
        return 0.0
    grid = _box_grid(last_center, last_size)
    origin = np.array([x0, y0], dtype=np.float64)
    centre_of_first = origin if k == 1 else origin + (k - 1) / 2.0
    start = _in_window(grid, centre_of_first, k).astype(np.float32).reshape(-1, 1, 2)
    after = _window(frame, None, (x0, y0), (pw, ph), k)
    moved, good = _followed(previous.gray, after, start, None, CONTINUITY_WINDOW,
                            CONTINUITY_LEVELS, CONTINUITY_ROUND_TRIP)
    placed = moved.astype(np.float64) * k + centre_of_first
    half = np.array([float(size[0]), float(size[1])]) / 2.0
    inside = (np.abs(placed - np.array([float(center[0]), float(center[1])])) <= half).all(axis=1)
    return float((good & inside).mean())


def _box_grid(center: Sequence[float], size: Sequence[float]) -> np.ndarray:
    """(GRID * GRID, 2) points on a lattice inside the box (center, size)."""
    offsets = (np.arange(GRID) + 0.5) / GRID - 0.5
    return np.stack(np.meshgrid(float(center[0]) + offsets * float(size[0]),
                                float(center[1]) + offsets * float(size[1])),
                    axis=-1).reshape(-1, 2)


def _followed(before: np.ndarray, after: np.ndarray, start: np.ndarray,
              guess: np.ndarray | None, window: int, levels: int, round_trip: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """((N, 2) where Lucas-Kanade moves the (N, 1, 2) float32 ``start`` points of ``before``
    in ``after``, (N,) whether each was found there and followed back within ``round_trip``
    pixels of its start); the search starts at ``guess`` where given."""
    params = {"winSize": (window, window), "maxLevel": levels}
    if guess is None:
        moved, found, _ = cv2.calcOpticalFlowPyrLK(before, after, start, None, **params)
    else:
        moved, found, _ = cv2.calcOpticalFlowPyrLK(before, after, start, guess.copy(),
                                                   flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **params)
    # Back from where each point went, with no hint of where it started.
    back, found_back, _ = cv2.calcOpticalFlowPyrLK(after, before, moved, None, **params)
    moved, back = moved.reshape(-1, 2), back.reshape(-1, 2)
    good = ((found.ravel() == 1) & (found_back.ravel() == 1)
            & (np.linalg.norm(back - start.reshape(-1, 2), axis=1) < round_trip))
    return moved, good


def _in_window(points: np.ndarray, centre_of_first: np.ndarray, shrink: int) -> np.ndarray:
    """Frame points in the pixels of a window whose first pixel's centre is at
    ``centre_of_first`` and whose pixels are ``shrink`` frame pixels apart."""
    moved = points - centre_of_first
    return moved if shrink == 1 else moved / float(shrink)


def consistent_step(measured: np.ndarray, last: np.ndarray | None) -> bool:
    """Whether a measured own step continues the ``last`` counted one (None: nothing counted
    yet, so nothing to contradict)."""
    if last is None:
        return True
    change = float(np.hypot(*(measured - last)))
    return change <= STEP_CHANGE + STEP_SHARE * float(np.hypot(*last))

