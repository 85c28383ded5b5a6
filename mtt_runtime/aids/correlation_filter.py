"""A correlation filter learnt online on each target, which moves the network's box onto the
target where its peak is clear.

The network's response has a coarse grid (16 crop pixels a cell) and, at a quarter of the
paper's width, little detail: on a dark target over dark, structured ground its box slides with
the background a few pixels a frame. A discriminative correlation filter (MOSSE / DSST's
closed form over several feature channels) learnt from the target's own boxes places such a
target to a pixel. Under ``correlation_filter: 1`` the filter is evaluated on a square region
twice the target's size about the network's box; where its peak stands out of the response
(peak-to-sidelobe ratio at least ``MIN_PSR``) the centre moves to it, and after the frame the
filter learns the final box at rate ``LEARNING_RATE``. The region is measured in the target's
size, so the network's size answer rescales the filter and the network still picks where to
look: a filter lost on the ground is brought back by the network's next box.

A camouflaged target the network has lost sits towards the edge of that region, where the
window fades it, and the filter's peak stays on the ground. ``best_filter_peak`` therefore also
searches about the target's constant-velocity prediction where that lies apart from the
network's box, and takes the peak found there only where it is another peak, a much clearer one
and a clear one in itself: where both find the same peak the network's box keeps the search
centred (searching about the filter's own last answer lets a filter drift with the ground).

Features, on a ``SIDE`` x ``SIDE`` patch: grey level, ``ORIENTATIONS`` channels of gradient
magnitude binned by orientation (edges, which hold on a dark target), and Lab's two colour
channels; each made zero-mean and tapered by a Hann window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .base import Aid, AidState, AidTarget
from .halving import halved, halving_factor
from .peak import parabola_offset

__all__ = ["CHANNELS", "MIN_PSR", "SIDE", "CorrelationFilter", "FilterState", "best_filter_peak",
           "filter_peak", "learnt_filter", "new_filter"]

# The patch side the filter works at, whatever the target's size (a 64-point FFT is cheap).
SIDE = 64
# A region whose side passes this many frame pixels (a target of over 256 px, the square root
# of its area) is first shrunk by a power of two (halved, 2 x 2 means) to at most this side,
# then cut and shrunk to SIDE as any other: the cut's time stays bounded. The suites'
# regions (at most 2 x 105 px on real, real-96 and uav-test) and the cup clip's (334 px) are
# cut at full resolution.
REGION_CAP = 512
# The region's side is sqrt((1 + PADDING) w * (1 + PADDING) h): twice the target's size, so the
# target fills a quarter of it and the ground does not outweigh it.
PADDING = 1.0
# The desired response: a Gaussian of this standard deviation relative to the target's size.
LABEL_SIGMA = 0.1
# Regularisation, relative to the mean spectral energy of the learnt features.
REGULARISATION = 1e-2
# Each frame's box weighs this much in the learnt filter (a running average).
LEARNING_RATE = 0.02
# A peak less clear than this (peak minus the sidelobe's mean, in its standard deviations) leaves
# the network's box as it is.
MIN_PSR = 5.0
# The sidelobe is the response outside this many cells either side of the peak (the label's
# lobe, LABEL_SIGMA * SIDE / (1 + PADDING) = 3.2 cells, reaches a little past it; MIN_PSR was
# chosen with this width).
PEAK_HALF_WIDTH = 5
# The prediction is searched too where it lies this far from the network's box (in the target's
# size, the square root of its area); nearer, the first search covers it.
PREDICTION_MIN_OFFSET = 0.1
# Its peak replaces the first search's where the two lie this far apart (in the target's size)
# and its peak-to-sidelobe ratio is this many times the first's and at least
# OTHER_PEAK_MIN_PSR: a faint peak met while the target is hidden is a patch of ground that,
# once learnt, holds the box against the network's return to the target.
OTHER_PEAK_MIN_OFFSET = 0.25
OTHER_PEAK_MIN_RATIO = 1.5
OTHER_PEAK_MIN_PSR = 2 * MIN_PSR
# Where the presence rule asks (``CorrelationFilter.confirms``), a search candidate whose
# peak-to-sidelobe ratio is below CONFIRM_PSR, or a held box whose ratio is below HOLD_PSR,
# does not show the target. On the generated validation clips a look-alike of the target's
# colour and size scores under 16, the target itself over 24; a held target on real imagery
# changes its look faster than the filter learns it, and drops to 15 while still in view.
# Chosen on uav-lt-val and real-lt-val (weights/README.md, "Presence").
CONFIRM_PSR = 18.0
HOLD_PSR = 12.0
# The filter's own level (its peaks' running ratio, each frame this much of it) must reach
# MIN_LEVEL for it to judge at all: on a dark or plain target its peaks stay near 5 to 9.
# 15 ahead of 12 and 18 on real-val's OPE and real-lt-val's long-term figures together.
LEVEL_RATE = 0.1
MIN_LEVEL = 15.0
ORIENTATIONS = 6
CHANNELS = 1 + ORIENTATIONS + 2

_WINDOW = np.outer(np.hanning(SIDE), np.hanning(SIDE)).astype(np.float32)
# Where each pixel's orientation bins start in a pixel-major (SIDE, SIDE, ORIENTATIONS) image.
_BIN_BASE = np.arange(SIDE * SIDE) * ORIENTATIONS


def _label_spectrum() -> np.ndarray:
    """The conjugate spectrum of the desired response, peaked at patch cell (0, 0)."""
    sigma = LABEL_SIGMA * SIDE / (1.0 + PADDING)
    d = np.minimum(np.arange(SIDE), SIDE - np.arange(SIDE)).astype(np.float64)
    g = np.exp(-0.5 * (d[:, None] ** 2 + d[None, :] ** 2) / sigma ** 2)
    return np.conj(np.fft.fft2(g)).astype(np.complex64)


_LABEL = _label_spectrum()


@dataclass(frozen=True, eq=False)
class FilterState(AidState):
    """One target's learnt filter, in the Fourier domain (``SIDE`` x ``SIDE``). Never changed
    in place (its arrays are read-only): learning makes a new one, so states may share it."""

    numerator: np.ndarray  # (CHANNELS, SIDE, SIDE) complex64
    denominator: np.ndarray  # (SIDE, SIDE) float32: the features' summed energy
    # () float64: the running peak-to-sidelobe ratio of the filter's peaks on the boxes it
    # learnt (how well it knows the target; None before any, and in older snapshots).
    level: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.numerator.flags.writeable = False
        self.denominator.flags.writeable = False
        if self.level is not None:
            self.level.flags.writeable = False

    def check(self) -> None:
        numerator, denominator = self.numerator, self.denominator
        shape = (SIDE, SIDE)
        if (numerator.dtype != np.complex64 or numerator.shape != (CHANNELS, *shape)
                or not np.isfinite(numerator).all()):
            raise ValueError(f"numerator {numerator.dtype} {numerator.shape} is not "
                             f"{CHANNELS} finite complex spectra of {shape}")
        if (denominator.dtype != np.float32 or denominator.shape != shape
                or not np.isfinite(denominator).all() or (denominator < 0).any()):
            raise ValueError(f"denominator {denominator.dtype} {denominator.shape} is not a "
                             f"non-negative finite spectrum of {shape}")
        level = self.level
        if level is not None and (level.shape != () or level.dtype.kind != "f"
                                  or not np.isfinite(level) or float(level) < 0.0):
            raise ValueError(f"level {level!r} is not a non-negative number")


class CorrelationFilter(Aid):
    """The aid: the box's centre moves to the filter's clear peak; the filter learns the final
    box."""

    name = "correlation_filter"

    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> FilterState:
        return new_filter(frame, center, size)

    def refine(self, state: AidState, frame: np.ndarray, target: AidTarget, center: np.ndarray,
               size: np.ndarray) -> tuple[np.ndarray, np.ndarray, None]:
        assert isinstance(state, FilterState)
        # About the network's box, not the lead: a fast target leaves the lead's region; and
        # about the constant-velocity prediction, where the network lost the target.
        peak, psr = best_filter_peak(state, frame, center, target.center + target.velocity, size)
        return (peak if psr >= MIN_PSR else center), size, psr

    def confirms(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
                 size: np.ndarray, candidate: bool) -> bool | None:
        if state is None or state.level is None or float(state.level) < MIN_LEVEL:
            return None  # a filter whose own peaks are this faint cannot tell the target apart
        assert isinstance(state, FilterState)
        psr = filter_peak(state, frame, center, size)[1]
        return psr >= (CONFIRM_PSR if candidate else HOLD_PSR)

    def learn(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
              size: np.ndarray, note: float | None) -> FilterState:
        if state is None:  # a target from a tracker without the filter starts one here
            return new_filter(frame, center, size)
        assert isinstance(state, FilterState)
        learnt = learnt_filter(state, frame, center, size)
        if note is None:
            return replace(learnt, level=state.level)
        level = note if state.level is None else (
            (1.0 - LEVEL_RATE) * float(state.level) + LEVEL_RATE * note)
        return replace(learnt, level=np.array(level, np.float64))


def new_filter(frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> FilterState:
    """The filter learnt from one box (center, size) of ``frame`` (uint8 BGR)."""
    spectrum = _feature_spectrum(frame, center, size)
    return FilterState(_LABEL[None] * spectrum, _energy(spectrum))


def learnt_filter(state: FilterState, frame: np.ndarray, center: np.ndarray, size: np.ndarray
                  ) -> FilterState:
    """``state`` after learning the box (center, size) of ``frame`` at ``LEARNING_RATE``."""
    spectrum = _feature_spectrum(frame, center, size)
    keep = np.float32(1.0 - LEARNING_RATE)
    rate = np.float32(LEARNING_RATE)
    energy = _energy(spectrum)
    # In place on the fresh spectrum: each 9 x 64 x 64 temporary costs more than its arithmetic.
    np.multiply(_LABEL, spectrum, out=spectrum)
    spectrum *= rate
    numerator = keep * state.numerator
    numerator += spectrum
    return FilterState(numerator, keep * state.denominator + rate * energy)


def filter_peak(state: FilterState, frame: np.ndarray, center: np.ndarray, size: np.ndarray
                ) -> tuple[np.ndarray, float]:
    """(centre, peak-to-sidelobe ratio) of the filter's strongest response in the region of the
    box (center, size) of ``frame``."""
    spectrum = _feature_spectrum(frame, center, size)
    energy = state.denominator
    product = np.conj(state.numerator)
    product *= spectrum
    gain = product.sum(axis=0) / (
        energy + np.float32(REGULARISATION) * energy.mean() + np.float32(1e-9))
    response = cv2.idft(np.ascontiguousarray(gain, np.complex64).view(np.float32).reshape(
        SIDE, SIDE, 2), flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
    py, px = np.unravel_index(int(np.argmax(response)), response.shape)
    psr = _peak_to_sidelobe(response, py, px)
    fx = px + parabola_offset(response[py, (px - 1) % SIDE], response[py, px],
                           response[py, (px + 1) % SIDE])
    fy = py + parabola_offset(response[(py - 1) % SIDE, px], response[py, px],
                           response[(py + 1) % SIDE, px])
    # The response is circular: a peak past the middle is a shift the other way.
    if fx > SIDE / 2:
        fx -= SIDE
    if fy > SIDE / 2:
        fy -= SIDE
    cell = _cell(size)
    return np.array([float(center[0]) + fx * cell, float(center[1]) + fy * cell]), psr


def best_filter_peak(state: FilterState, frame: np.ndarray, center: np.ndarray,
                     predicted: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, peak-to-sidelobe ratio) of the filter's peak about the network's box (center,
    size), or about the target's ``predicted`` centre where that finds another, much clearer
    peak."""
    peak, psr = filter_peak(state, frame, center, size)
    scale = math.sqrt(max(float(size[0]) * float(size[1]), 1.0))
    if math.dist(predicted, center) <= PREDICTION_MIN_OFFSET * scale:
        return peak, psr
    other, other_psr = filter_peak(state, frame, predicted, size)
    if (other_psr >= OTHER_PEAK_MIN_PSR and other_psr > OTHER_PEAK_MIN_RATIO * psr
            and math.dist(other, peak) > OTHER_PEAK_MIN_OFFSET * scale):
        return other, other_psr
    return peak, psr


def _cell(size: np.ndarray) -> float:
    """Frame pixels per patch cell for a box of ``size``: the region's side over ``SIDE``."""
    return _region(size)[0] / SIDE


def _region(size: np.ndarray) -> tuple[float, int]:
    """(the region's side in frame pixels, the power of two the frame is shrunk by before the
    cut) for a box of ``size``. A region larger than ``SIDE`` is cut and shrunk: its side is
    whole pixels, and whole blocks where it passes ``REGION_CAP``."""
    w, h = max(float(size[0]), 0.0), max(float(size[1]), 0.0)
    side = max(1.0, math.sqrt((1.0 + PADDING) * w * (1.0 + PADDING) * h))
    if side <= SIDE:
        return side, 1
    whole = round(side)
    shrink = halving_factor(whole, whole, REGION_CAP)
    return (whole if shrink == 1 else round(whole / shrink) * shrink), shrink


def _feature_spectrum(frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The features' 2-D spectra (CHANNELS, SIDE, SIDE) of the square region about ``center``.
    The label peaks at cell (0, 0): a response there means no shift, wherever the target lies
    in the patch, as the correlation is circular."""
    region_side, shrink = _region(size)
    cell = region_side / SIDE
    if frame.dtype != np.uint8:
        frame, center = _uint8_window(frame, center, cell)
    if cell > 1.0:
        # Cut (edges replicated) and shrunk by area: warpAffine would point-sample a large
        # target (it takes INTER_AREA for INTER_LINEAR). Patch cell u then lies at frame
        # x = centre + (u - (SIDE - 1) / 2) * cell, as below.
        side = round(cell * SIDE)
        if shrink > 1:
            frame, center, shrink = _shrunk_window(frame, center, side, shrink)
            side //= shrink
        region = cv2.getRectSubPix(frame, (side, side), (float(center[0]), float(center[1])))
        patch = cv2.resize(region, (SIDE, SIDE), interpolation=cv2.INTER_AREA)
    else:
        half = (SIDE - 1) / 2.0
        warp = np.array([[1.0 / cell, 0.0, half - float(center[0]) / cell],
                         [0.0, 1.0 / cell, half - float(center[1]) / cell]])
        patch = cv2.warpAffine(frame, warp, (SIDE, SIDE), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
    if patch.ndim == 2:
        patch = cv2.cvtColor(patch, cv2.COLOR_GRAY2BGR)
    # OpenCV's 8-bit conversions: a fraction of the float ones' time.
    grey = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY).astype(np.float32) * np.float32(1.0 / 255.0)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    magnitude, angle = cv2.cartToPolar(gx, gy)
    # Orientation (mod pi) in bins [0, ORIENTATIONS); each pixel's magnitude is shared by its
    # two nearest bins, linearly.
    position = np.mod(angle, np.float32(np.pi)) * np.float32(ORIENTATIONS / np.pi)
    lower = np.floor(position)
    upper_share = (position - lower) * magnitude
    lower_bin = lower.astype(np.intp).ravel() % ORIENTATIONS
    # Built pixel-major: one box filter then runs over the bins as channels of one image.
    binned = np.zeros(SIDE * SIDE * ORIENTATIONS, np.float32)
    binned[_BIN_BASE + lower_bin] = (magnitude - upper_share).ravel()
    binned[_BIN_BASE + (lower_bin + 1) % ORIENTATIONS] = upper_share.ravel()
    smoothed = cv2.blur(binned.reshape(SIDE, SIDE, ORIENTATIONS), (3, 3))
    # 8-bit Lab holds a* + 128 and b* + 128.
    lab = cv2.cvtColor(patch, cv2.COLOR_BGR2Lab)
    channels = np.empty((CHANNELS, SIDE, SIDE), np.float32)
    channels[0] = grey
    # The square root on the contiguous image, then one strided copy (a third of the time).
    channels[1:1 + ORIENTATIONS] = np.moveaxis(np.sqrt(smoothed + np.float32(1e-6)), 2, 0)
    channels[1 + ORIENTATIONS:] = np.moveaxis(lab[:, :, 1:], 2, 0)
    channels[1 + ORIENTATIONS:] *= np.float32(0.01)
    channels -= channels.mean(axis=(1, 2), keepdims=True)
    channels *= _WINDOW
    # OpenCV's DFT: several times faster than NumPy's on 64 x 64 float32.
    spectra = np.empty((CHANNELS, SIDE, SIDE), np.complex64)
    for k in range(CHANNELS):
        spectra[k] = cv2.dft(channels[k], flags=cv2.DFT_COMPLEX_OUTPUT).view(np.complex64)[..., 0]
    return spectra


def _uint8_window(frame: np.ndarray, center: np.ndarray, cell: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The part of a float frame (0..255) that the region about ``center`` reads, in uint8, and
    the centre in its pixels: only those pixels are converted, not the whole frame. Where the
    region passes the frame's edge the window ends there too, so edges replicate alike."""
    # The region's half side and the interpolation's margin.
    x0, y0, x1, y1 = _window_bounds(frame, center, cell * SIDE / 2.0 + 2.0)
    window = np.clip(frame[y0:y1, x0:x1], 0, 255).astype(np.uint8)
    return window, np.array([float(center[0]) - x0, float(center[1]) - y0])


def _shrunk_window(frame: np.ndarray, center: np.ndarray, side: int, shrink: int
                   ) -> tuple[np.ndarray, np.ndarray, int]:
    """The part of ``frame`` that the region of ``side`` about ``center`` reads (cut at the
    frame's edges), each pixel the mean of a ``shrink`` x ``shrink`` block (a power of two),
    the centre in its pixels and the factor (less than ``shrink`` where the window is cut
    thinner than its blocks: a region all but off the frame)."""
    # The region's half side and the interpolation's margin.
    x0, y0, x1, y1 = _window_bounds(frame, center, side / 2.0 + 2.0 * shrink)
    shrink = min(shrink, halving_factor(x1 - x0, y1 - y0, 0.0))
    small = halved(frame[y0:y1, x0:x1], shrink)
    # Window pixel u covers frame pixels x0 + shrink u .. x0 + shrink u + shrink - 1.
    offset = np.array([x0, y0], np.float64) + (shrink - 1) / 2.0
    return small, (np.asarray(center, np.float64) - offset) / shrink, shrink


def _window_bounds(frame: np.ndarray, center: np.ndarray, reach: float
                   ) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the pixels within ``reach`` of ``center``, cut at the frame's edges
    (never empty)."""
    h, w = frame.shape[:2]
    x0 = min(max(math.floor(float(center[0]) - reach), 0), w - 1)
    y0 = min(max(math.floor(float(center[1]) - reach), 0), h - 1)
    x1 = max(min(math.ceil(float(center[0]) + reach) + 1, w), x0 + 1)
    y1 = max(min(math.ceil(float(center[1]) + reach) + 1, h), y0 + 1)
    return x0, y0, x1, y1


def _energy(spectrum: np.ndarray) -> np.ndarray:
    return (spectrum.real ** 2 + spectrum.imag ** 2).sum(axis=0).astype(np.float32)


def _peak_to_sidelobe(response: np.ndarray, py: int, px: int) -> float:
    """(peak - mean) / std of the response outside a window about the peak."""
    rows = np.arange(py - PEAK_HALF_WIDTH, py + PEAK_HALF_WIDTH + 1) % SIDE
    cols = np.arange(px - PEAK_HALF_WIDTH, px + PEAK_HALF_WIDTH + 1) % SIDE
    near = response[np.ix_(rows, cols)]
    n = response.size - near.size
    total = float(response.sum()) - float(near.sum())
    squares = float(np.square(response).sum()) - float(np.square(near).sum())
    mean = total / n
    spread = math.sqrt(max(squares / n - mean * mean, 0.0))
    return (float(response[py, px]) - mean) / (spread + 1e-12)

