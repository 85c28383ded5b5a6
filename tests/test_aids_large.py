"""The aids on a huge target: a 1500x1000 box on a 3840x2160 frame keeps a bounded state and is
still followed, while a box of the suites' sizes keeps the state it had at full resolution."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from benchmarks.aids_large import HeldTarget
from mtt_runtime.aids import active_aids, box_refine, correlation_filter, target_flow
from mtt_runtime.aids.background import background_motion, grey_uint8, zoom_frame
from mtt_runtime.aids.chain import AidChain
from mtt_runtime.aids.halving import halved, halving_factor
from mtt_runtime.aids.target_flow import FlowPatch, FlowTrack
from mtt_runtime.snapshot import aid_arrays

FRAME_WH = (3840, 2160)
BODY_WH = (1500, 1000)
SIZE = np.array(BODY_WH, dtype=np.float64)
# The body's top-left corner on the first frame, and its step to the second (frame pixels).
CORNER = (1100, 500)
STEP = (60, 30)
# What the aids of one target may hold, all arrays together (the flow's window at full
# resolution was 8.3 MB).
MAX_STATE_BYTES = 1_000_000
ALL_AIDS = SimpleNamespace(camera_zoom=1, correlation_filter=1, target_flow=1, box_refine=1)


def _smooth_noise(seed: int, wh: tuple[int, int]) -> np.ndarray:
    """Colour noise of a quarter the resolution, blurred and scaled up: texture at every scale
    the aids look at."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (wh[1] // 4, wh[0] // 4, 3), dtype=np.uint8)
    return cv2.resize(cv2.GaussianBlur(small, (5, 5), 0), wh, interpolation=cv2.INTER_LINEAR)


_GROUND = _smooth_noise(1, FRAME_WH)
_BODY = _smooth_noise(2, BODY_WH)


def _frame(corner: tuple[int, int]) -> np.ndarray:
    """The still ground with the body's top-left corner at ``corner``."""
    frame = _GROUND.copy()
    frame[corner[1]:corner[1] + BODY_WH[1], corner[0]:corner[0] + BODY_WH[0]] = _BODY
    return frame


def _center(corner: tuple[int, int]) -> np.ndarray:
    return np.array([corner[0] + (BODY_WH[0] - 1) / 2, corner[1] + (BODY_WH[1] - 1) / 2])


_MOVED = (CORNER[0] + STEP[0], CORNER[1] + STEP[1])


@pytest.fixture(scope="module")
def frames() -> tuple[np.ndarray, np.ndarray]:
    return _frame(CORNER), _frame(_MOVED)


def test_a_huge_targets_aid_state_stays_small(frames) -> None:
    background, (states,) = AidChain(active_aids(ALL_AIDS)).start(frames[0],
                                                                    [(_center(CORNER), SIZE)])
    arrays = aid_arrays(background, states)
    assert sum(a.nbytes for a in arrays.values()) < MAX_STATE_BYTES
    window = states["target_flow"].patch
    assert max(window.gray.shape) <= target_flow.WINDOW_CAP
    # The window covers the frame (three times the box, cut at its edges), shrunk by 8.
    assert window.shrink == 8 and window.gray.shape == (2160 // 8, 3840 // 8)


def test_each_aid_follows_a_huge_target(frames) -> None:
    before, after = frames
    center, truth = _center(CORNER), _center(_MOVED)
    step = np.array(STEP, dtype=np.float64)
    motion = background_motion(zoom_frame(before), zoom_frame(after), [(center, SIZE)])
    assert motion is not None
    measured = target_flow.own_step(target_flow.flow_patch(before, center, SIZE), after, center,
                                    SIZE, motion)
    assert measured is not None
    np.testing.assert_allclose(measured, step, atol=1.0)
    # The filter's cell is 2448 / 64 = 38 frame pixels: it places the body to a fraction of one.
    learnt = correlation_filter.new_filter(before, center, SIZE)
    peak, psr = correlation_filter.filter_peak(learnt, after, center, SIZE)
    assert psr >= correlation_filter.MIN_PSR
    assert np.hypot(*(peak - truth)) < 0.5 * np.hypot(*step)
    match = box_refine.best_match(after, center, SIZE, box_refine.first_patch(before, center,
                                                                             SIZE))
    assert match is not None and match[2] >= box_refine.MIN_PEAK
    assert np.hypot(*(match[0] - truth)) < 0.25 * np.hypot(*step)


def test_the_chain_moves_a_huge_box_that_the_network_left_behind(frames) -> None:
    before, after = frames
    chain = AidChain(active_aids(ALL_AIDS))
    center = _center(CORNER)
    background, (states,) = chain.start(before, [(center, SIZE)])
    target = HeldTarget(center, SIZE, np.zeros(2), background, states)
    seen = chain.before_crop(after, [target])
    centers, sizes, learnt = chain.after_decode(after, [target], seen, [center], [SIZE], 4.0)
    truth = _center(_MOVED)
    assert np.hypot(*(centers[0] - truth)) < 0.5 * np.hypot(*STEP)
    assert sum(a.nbytes for a in aid_arrays(background, learnt[0]).values()) < MAX_STATE_BYTES


@pytest.mark.parametrize("size", [(144.0, 96.0), (108.0, 258.0), (48.0, 32.0)])
def test_a_box_of_the_suites_sizes_keeps_its_full_resolution_state(monkeypatch, size) -> None:
    """The largest box on real, real-96 and uav-test (144 px), the cup clip's and the demo
    clip's: the same states as with no cap at all."""
    frame = _smooth_noise(3, (640, 480))
    center, box = np.array([320.3, 240.6]), np.array(size)
    capped = (correlation_filter.new_filter(frame, center, box),
              box_refine.first_patch(frame, center, box),
              target_flow.flow_patch(frame, center, box))
    monkeypatch.setattr(correlation_filter, "REGION_CAP", 10 ** 9)
    monkeypatch.setattr(box_refine, "REGION_CAP", 10 ** 9)
    monkeypatch.setattr(target_flow, "WINDOW_CAP", 10 ** 9)
    uncapped = (correlation_filter.new_filter(frame, center, box),
                box_refine.first_patch(frame, center, box),
                target_flow.flow_patch(frame, center, box))
    np.testing.assert_array_equal(capped[0].numerator, uncapped[0].numerator)
    np.testing.assert_array_equal(capped[1], uncapped[1])
    assert capped[2].shrink == 1 and capped[2].origin == uncapped[2].origin
    np.testing.assert_array_equal(capped[2].gray, uncapped[2].gray)
    # Its snapshot arrays are those of a state from before the cap: no shrink among them.
    assert set(FlowTrack(capped[2]).arrays()) == {"gray", "origin"}


def test_the_flows_window_is_the_grey_frame_whether_or_not_it_was_converted_once() -> None:
    frame = _smooth_noise(4, (640, 360))
    center, box = np.array([200.0, 150.0]), np.array([48.0, 32.0])
    own = target_flow.flow_patch(frame, center, box)
    shared = target_flow.flow_patch(frame, center, box, grey_uint8(frame))
    np.testing.assert_array_equal(own.gray, shared.gray)
    assert shared.gray.base is None  # its own pixels, not a view that keeps the frame's grey


def test_a_shrunk_window_rides_in_a_snapshot_and_a_bad_shrink_is_refused() -> None:
    track = FlowTrack(FlowPatch(np.zeros((270, 480), np.uint8), (10, 20), 8))
    arrays = track.arrays()
    assert int(arrays["shrink"]) == 8
    restored = FlowTrack.from_arrays(arrays).patch
    assert (restored.shrink, restored.origin) == (8, (10, 20))
    np.testing.assert_array_equal(restored.gray, track.patch.gray)
    for bad in (np.array(3), np.array(0), np.array(2.0), np.array([2])):
        with pytest.raises(ValueError, match="shrink"):
            FlowTrack.from_arrays({**arrays, "shrink": bad})


def test_halving_averages_whole_blocks_and_stops_at_one_pixel() -> None:
    image = np.arange(6 * 9, dtype=np.uint8).reshape(6, 9) * 4
    out = halved(image, 2)
    # The ninth column is left out; each pixel is its 2 x 2 block's mean.
    assert out.shape == (3, 4)
    blocks = image[:, :8].reshape(3, 2, 4, 2).astype(np.float64).mean(axis=(1, 3))
    np.testing.assert_allclose(out, blocks, atol=0.5)
    assert halving_factor(3840, 2160, 640) == 8
    assert halving_factor(640, 480, 640) == 1
    # A window one pixel wide is never halved, however long.
    assert halving_factor(1, 5000, 640) == 1
    assert halving_factor(3, 5000, 640) == 2
