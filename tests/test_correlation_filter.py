"""The correlation filter learnt online: where its peak lies, when it is clear, how it follows a
target's size, and the tracker's state and snapshot under ``correlation_filter``."""

from __future__ import annotations

import numpy as np
import pytest
from snapshot_replay import check_snapshot_continues
from textured_scenes import FRAME_WH, SIZE, box_around, paste, texture

from mtt_runtime import snapshot
from mtt_runtime.aids.correlation_filter import (
    CHANNELS,
    MIN_PSR,
    OTHER_PEAK_MIN_PSR,
    OTHER_PEAK_MIN_RATIO,
    SIDE,
    best_filter_peak,
    filter_peak,
    learnt_filter,
    new_filter,
)
from mtt_runtime.snapshot import SnapshotError
from mtt_runtime.tracker import TargetState, Tracker


def _frame(center: tuple[float, float], scale: float = 1.0, target_seed: int = 0
           ) -> np.ndarray:
    """A faint background with a textured target of SIZE * scale whose centre is exactly
    ``center`` (sub-pixel positions by warping the target's own texture)."""
    frame = (100 + texture(50, FRAME_WH) // 6).astype(np.uint8)
    paste(frame, target_seed, center, SIZE * scale)
    return frame


@pytest.mark.parametrize("shift", [(0.0, 0.0), (6.0, -4.0), (-9.5, 7.25), (14.0, 3.0)])
def test_the_peak_lies_on_the_shifted_target(shift) -> None:
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    truth = start + np.array(shift)
    peak, psr = filter_peak(state, _frame(tuple(truth)), start, SIZE)
    # One filter cell is sqrt(2 w * 2 h) / SIDE = 1.08 frame pixels here.
    np.testing.assert_allclose(peak, truth, atol=0.6)
    assert psr >= MIN_PSR


def test_the_region_follows_the_targets_size() -> None:
    # The filter is measured in the target's size: learnt at one size, it finds the target at
    # 1.25 times that size when given the larger box.
    start = np.array([160.0, 118.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    truth = start + np.array([5.0, 4.0])
    peak, psr = filter_peak(state, _frame(tuple(truth), scale=1.25), start, SIZE * 1.25)
    np.testing.assert_allclose(peak, truth, atol=1.0)
    assert psr >= MIN_PSR


@pytest.mark.parametrize("scale", [0.3, 2.0])
def test_a_small_or_large_target_is_found_where_it_moved(scale: float) -> None:
    # A 12x9 box is upsampled into the patch; a 80x60 one is cut and shrunk by area.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start), scale=scale), start, SIZE * scale)
    truth = start + np.array([3.0, -2.0]) * scale
    peak, psr = filter_peak(state, _frame(tuple(truth), scale=scale), start, SIZE * scale)
    np.testing.assert_allclose(peak, truth, atol=0.6 * scale + 0.2)
    assert psr >= MIN_PSR


@pytest.mark.parametrize("center, size", [((150.0, 120.0), (40.0, 30.0)),
                                          ((5.0, 3.0), (60.0, 50.0)),
                                          ((-30.0, 300.0), (20.0, 20.0)),
                                          ((160.0, 120.0), (300.0, 220.0))])
def test_a_float_frame_reads_as_its_uint8_twin(center, size) -> None:
    # A float frame is converted only where the region reads it; inside the frame, across its
    # edge, off it and larger than it, the peak is the uint8 frame's to the bit.
    frame = _frame((150.0, 120.0))
    state = new_filter(frame, np.array([150.0, 120.0]), SIZE)
    c, s = np.array(center), np.array(size)
    want = filter_peak(state, frame, c, s)
    for dtype in (np.float32, np.float64):
        got = filter_peak(state, frame.astype(dtype), c, s)
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1] == want[1]


def test_another_scene_gives_no_clear_peak() -> None:
    # Where the target and the ground it was learnt on are gone (the view cut away, say), the
    # response has no peak that stands out: the network's box stands.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    _, psr_same = filter_peak(state, _frame(tuple(start)), start, SIZE)
    _, psr_other = filter_peak(state, texture(77, FRAME_WH), start, SIZE)
    assert psr_other < MIN_PSR < psr_same


def test_learning_moves_the_filter_toward_the_new_appearance() -> None:
    # A target that changed its texture is found more clearly after the filter learns it a few
    # times, and learning leaves the state it was given untouched.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    before = state.numerator.copy()
    changed = _frame(tuple(start), target_seed=9)
    _, psr_before = filter_peak(state, changed, start, SIZE)
    learnt = state
    for _ in range(20):
        learnt = learnt_filter(learnt, changed, start, SIZE)
    _, psr_after = filter_peak(learnt, changed, start, SIZE)
    assert psr_after > psr_before + 3.0
    np.testing.assert_array_equal(state.numerator, before)


def test_a_flat_frame_gives_no_clear_peak_and_nothing_non_finite() -> None:
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    peak, psr = filter_peak(state, np.full((240, 320, 3), 90, np.uint8), start, SIZE)
    assert np.isfinite(peak).all() and psr < MIN_PSR
    flat = new_filter(np.full((240, 320, 3), 90, np.uint8), start, SIZE)
    peak, psr = filter_peak(flat, _frame(tuple(start)), start, SIZE)
    assert np.isfinite(peak).all() and np.isfinite(psr)


def test_a_target_the_networks_box_missed_is_found_about_the_prediction() -> None:
    # The target moved out of the region about the network's box (its window fades it there);
    # the prediction, a few pixels off, finds it.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    truth = start + np.array([36.0, 27.0])
    frame = _frame(tuple(truth))
    missed, _ = filter_peak(state, frame, start, SIZE)
    assert np.hypot(*(missed - truth)) > 10.0
    peak, psr = best_filter_peak(state, frame, start, truth + np.array([3.0, -2.0]), SIZE)
    np.testing.assert_allclose(peak, truth, atol=0.6)
    assert psr >= MIN_PSR


@pytest.mark.parametrize("veil, taken", [(0.3, False), (0.6, True)])
def test_only_a_clear_peak_at_the_prediction_takes_the_box(veil: float, taken: bool) -> None:
    # The target seen through a veil of other texture at the prediction, nothing of it at the
    # network's box. Seen faintly, its peak is more than 1.5 times the first search's yet not
    # clear in itself (a patch of ground met while the target is hidden looks the same): the
    # network's search stands. Seen plainly, the box goes to it.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    truth = start + np.array([36.0, 27.0])
    frame = (veil * _frame(tuple(truth)) + (1 - veil) * texture(91, FRAME_WH)).astype(np.uint8)
    predicted = truth + np.array([3.0, -2.0])
    first, first_psr = filter_peak(state, frame, start, SIZE)
    other, other_psr = filter_peak(state, frame, predicted, SIZE)
    assert other_psr > OTHER_PEAK_MIN_RATIO * first_psr
    assert np.hypot(*(other - truth)) < 3.0 and np.hypot(*(first - truth)) > 10.0
    assert (other_psr >= OTHER_PEAK_MIN_PSR) == taken
    peak, psr = best_filter_peak(state, frame, start, predicted, SIZE)
    np.testing.assert_array_equal(peak, other if taken else first)
    assert psr == (other_psr if taken else first_psr)


@pytest.mark.parametrize("predicted", [(170.0, 135.0), (152.0, 121.0)])
def test_the_networks_search_stands_where_the_prediction_finds_the_same_peak(predicted) -> None:
    # Both searches find the one target (the prediction far from the network's box, or so near
    # that it is not searched): the answer is the search about the network's box, to the bit.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    frame = _frame((162.0, 128.0))
    want = filter_peak(state, frame, start, SIZE)
    got = best_filter_peak(state, frame, start, np.array(predicted), SIZE)
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1] == want[1]


def test_a_look_alike_at_the_prediction_does_not_take_the_box() -> None:
    # Two copies of the target: one at the network's box, one at the prediction. The second is
    # as clear as the first, not much clearer, so the network's choice stands.
    start = np.array([150.0, 120.0])
    state = new_filter(_frame(tuple(start)), start, SIZE)
    near, twin = start + np.array([2.0, 1.0]), start + np.array([60.0, 0.0])
    frame, other = _frame(tuple(near)), _frame(tuple(twin))
    x0, y0 = int(twin[0] - 25), int(twin[1] - 20)
    frame[y0:y0 + 40, x0:x0 + 50] = other[y0:y0 + 40, x0:x0 + 50]
    at_twin, twin_psr = filter_peak(state, frame, twin + 1.0, SIZE)
    assert np.hypot(*(at_twin - twin)) < 1.0 and twin_psr >= MIN_PSR
    peak, _ = best_filter_peak(state, frame, start, twin + 1.0, SIZE)
    np.testing.assert_allclose(peak, near, atol=0.6)


def _moving_clip(frames: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    centers = [np.array([120.0 + 3.0 * k, 110.0 + 1.5 * k]) for k in range(frames)]
    return [_frame(tuple(c)) for c in centers], centers


def _box(center: np.ndarray) -> tuple[float, float, float, float]:
    return box_around(center, SIZE)


def test_the_tracker_keeps_a_filter_only_under_correlation_filter(small_model_dir) -> None:
    frames, centers = _moving_clip(2)
    on = Tracker(small_model_dir, constants={"correlation_filter": 1})
    on.init(frames[0], _box(centers[0]))
    state = on.states[0].aids["correlation_filter"]
    assert state is not None
    assert state.numerator.shape == (CHANNELS, SIDE, SIDE)
    on.update(frames[1])
    assert on.states[0].aids["correlation_filter"] is not state  # a new filter each frame
    off = Tracker(small_model_dir)
    off.init(frames[0], _box(centers[0]))
    off.update(frames[1])
    assert "correlation_filter" not in off.states[0].aids


def test_the_filter_holds_a_target_the_untrained_network_loses(small_model_dir) -> None:
    # The test model's network is untrained: its boxes wander. The filter's peak brings each box
    # back onto the moving target.
    frames, centers = _moving_clip(12)
    errors = {}
    for on in (0, 1):
        tracker = Tracker(small_model_dir, constants={"correlation_filter": on,
                                                      "lr": 0.0})
        tracker.init(frames[0], _box(centers[0]))
        boxes = [tracker.update(f).box for f in frames[1:]]
        got = np.array([(x + (w - 1) / 2, y + (h - 1) / 2) for x, y, w, h in boxes])
        errors[on] = np.hypot(*(got - np.array(centers[1:])).T)
    assert errors[1].max() < 1.0
    assert errors[0].max() > 5.0


def test_a_snapshot_under_correlation_filter_continues_identically(small_model_dir) -> None:
    frames, centers = _moving_clip(7)
    check_snapshot_continues(small_model_dir, {"correlation_filter": 1}, frames,
                             _box(centers[0]))


def test_targets_tracked_together_each_keep_their_own_filter(small_model_dir) -> None:
    # Two targets in one batched frame give the boxes each gives alone.
    frames, centers = _moving_clip(6)
    other = [np.array([60.0, 60.0]) + (c - centers[0]) * 0.5 for c in centers]
    for frame, c in zip(frames, other, strict=True):
        x0, y0 = (c - 10.0).round().astype(int)
        frame[y0:y0 + 20, x0:x0 + 20] = texture(4, (20, 20))
    box_b = (other[0][0] - 9.5, other[0][1] - 9.5, 20.0, 20.0)
    together = Tracker(small_model_dir, constants={"correlation_filter": 1})
    together.init_many(frames[0], [_box(centers[0]), box_b])
    both = [[r.box for r in together.update_many(f)] for f in frames[1:]]
    for k, box in enumerate((_box(centers[0]), box_b)):
        alone = Tracker(small_model_dir, constants={"correlation_filter": 1})
        alone.init(frames[0], box)
        np.testing.assert_allclose([alone.update(f).box for f in frames[1:]],
                                   [b[k] for b in both], atol=1e-3)


def test_turning_the_filter_on_or_off_mid_track_starts_or_drops_it(small_model_dir) -> None:
    frames, centers = _moving_clip(3)
    off = Tracker(small_model_dir)
    off.init(frames[0], _box(centers[0]))
    off.update(frames[1])
    on = Tracker(small_model_dir, constants={"correlation_filter": 1})
    states, _ = on.advance(frames[2], off.states)
    assert "correlation_filter" in states[0].aids  # started on this frame's box
    again, _ = off.advance(frames[2], states)
    assert "correlation_filter" not in again[0].aids


@pytest.mark.parametrize("damage", ["numerator_only", "denominator_only", "wrong_shape",
                                    "wrong_dtype", "nan", "negative_energy",
                                    "energy_wrong_shape"])
def test_a_snapshot_with_a_damaged_filter_is_refused(small_model_dir, damage: str) -> None:
    frames, centers = _moving_clip(2)
    tracker = Tracker(small_model_dir, constants={"correlation_filter": 1})
    tracker.init(frames[0], _box(centers[0]))
    arrays = snapshot.decode(tracker.states[0].to_bytes())
    numerator = "aid:correlation_filter:numerator"
    denominator = "aid:correlation_filter:denominator"
    if damage == "numerator_only":
        arrays.pop(denominator)
    elif damage == "denominator_only":
        arrays.pop(numerator)
    elif damage == "negative_energy":
        arrays[denominator] = -arrays[denominator]
    elif damage == "energy_wrong_shape":
        arrays[denominator] = arrays[denominator][:-1]
    elif damage == "wrong_shape":
        arrays[numerator] = arrays[numerator][:, :, :-1]
    elif damage == "wrong_dtype":
        arrays[numerator] = arrays[numerator].astype(np.complex128)
    else:
        arrays[numerator] = arrays[numerator].copy()
        arrays[numerator][0, 0, 0] = np.nan
    with pytest.raises(SnapshotError, match="correlation_filter: "):
        TargetState.from_bytes(snapshot.encode(arrays))
