"""The target's own flow: the step its points share beyond the ground's, when there is none, when
a measured step continues the last, and the tracker's box and state under ``target_flow``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from snapshot_replay import check_snapshot_continues
from textured_scenes import FRAME_WH, SIZE, box_around, paste, texture

from mtt_runtime.aids.background import background_motion, zoom_frame
from mtt_runtime.aids.target_flow import (
    FLOW_TOLERANCE,
    MIN_SIDE,
    TargetFlow,
    consistent_step,
    continued_share,
    flow_patch,
    own_step,
)
from mtt_runtime.tracker import Tracker

_GROUND = texture(1, (FRAME_WH[0] + 80, FRAME_WH[1] + 80), blur=7)


def _frame(ground: np.ndarray, bodies: list[tuple[int, np.ndarray, np.ndarray]]
           ) -> np.ndarray:
    """The ground shifted by ``ground`` (pixels), then each (seed, centre, size) body on it."""
    warp = np.array([[1.0, 0.0, ground[0] - 40.0], [0.0, 1.0, ground[1] - 40.0]])
    frame = cv2.warpAffine(_GROUND, warp, FRAME_WH, flags=cv2.INTER_LINEAR)
    for seed, center, size in bodies:
        paste(frame, seed, center, size)
    return frame


def _measured(before: np.ndarray, after: np.ndarray, center: np.ndarray,
              size: np.ndarray = SIZE, expected: np.ndarray | None = None) -> np.ndarray | None:
    motion = background_motion(zoom_frame(before), zoom_frame(after), [(center, size)])
    assert motion is not None
    return own_step(flow_patch(before, center, size), after, center, size, motion, expected)


@pytest.mark.parametrize(("ground_step", "target_step"), [
    ((2.0, -1.0), (-3.0, 1.5)),
    ((0.0, 0.0), (1.25, 0.5)),
    ((-4.0, 3.0), (5.0, 2.0)),
])
def test_the_step_is_the_targets_less_the_grounds(ground_step, target_step) -> None:
    ground, step = np.array(ground_step), np.array(target_step)
    center = np.array([150.3, 121.6])
    before = _frame(np.zeros(2), [(7, center, SIZE)])
    after = _frame(ground, [(7, center + step, SIZE)])
    measured = _measured(before, after, center)
    assert measured is not None
    np.testing.assert_allclose(measured, step - ground, atol=0.1)


def test_a_target_that_moves_with_the_ground_has_no_own_step() -> None:
    center, ground = np.array([150.0, 120.0]), np.array([3.0, -2.0])
    before = _frame(np.zeros(2), [(7, center, SIZE)])
    after = _frame(ground, [(7, center + ground, SIZE)])
    assert _measured(before, after, center) is None


def test_a_box_too_small_for_its_points_gives_no_step() -> None:
    center, small = np.array([150.0, 120.0]), np.array([MIN_SIDE - 1.0, 30.0])
    before = _frame(np.zeros(2), [(7, center, small)])
    after = _frame(np.zeros(2), [(7, center + (3.0, 0.0), small)])
    assert _measured(before, after, center, small) is None
    wide = np.array([MIN_SIDE + 8.0, 30.0])  # the same step measured on a box wide enough
    before = _frame(np.zeros(2), [(7, center, wide)])
    after = _frame(np.zeros(2), [(7, center + (3.0, 0.0), wide)])
    np.testing.assert_allclose(_measured(before, after, center, wide), (3.0, 0.0), atol=0.1)


def test_the_step_most_points_share_wins_where_a_median_would_mix_bodies() -> None:
    # Three bodies fill most of the box: the middle one (three of the grid's eight columns)
    # steps +3 px, the left one (two columns) -1 px, the right one (three columns, top half
    # only) +1 px. Sorted by step, the median lies on the +1 body.
    center = np.array([160.0, 120.0])
    box = np.array([60.0, 30.0])
    parts = [(11, (-22.5, 0.0), (15.0, 30.0), -1.0), (12, (-3.75, 0.0), (22.5, 30.0), 3.0),
             (13, (18.75, -7.5), (22.5, 15.0), 1.0)]
    before = _frame(np.zeros(2), [(seed, center + offset, np.array(wh))
                                  for seed, offset, wh, _ in parts])
    after = _frame(np.zeros(2), [(seed, center + offset + (step, 0.0), np.array(wh))
                                 for seed, offset, wh, step in parts])
    measured = _measured(before, after, center, box)
    assert measured is not None
    np.testing.assert_allclose(measured, (3.0, 0.0), atol=0.15)


def test_a_fast_target_is_found_from_its_last_own_step() -> None:
    center, step = np.array([150.0, 120.0]), np.array([24.0, -10.0])
    before = _frame(np.zeros(2), [(7, center, SIZE)])
    after = _frame(np.zeros(2), [(7, center + step, SIZE)])
    np.testing.assert_allclose(_measured(before, after, center, expected=step - (1.0, 0.5)),
                               step, atol=0.1)
    assert _measured(before, after, center) is None  # searched from the ground's step alone


def test_a_float_frame_reads_as_its_uint8_twin_and_an_edge_box_does_not_fail() -> None:
    center, step = np.array([150.0, 120.0]), np.array([2.0, 1.0])
    before = _frame(np.zeros(2), [(7, center, SIZE)])
    after = _frame(np.zeros(2), [(7, center + step, SIZE)])
    motion = background_motion(zoom_frame(before), zoom_frame(after), [(center, SIZE)])
    as_uint8 = own_step(flow_patch(before, center, SIZE), after, center, SIZE, motion)
    as_float = own_step(flow_patch(before.astype(np.float32), center, SIZE),
                        after.astype(np.float32), center, SIZE, motion)
    np.testing.assert_array_equal(as_float, as_uint8)
    for edge in (np.array([-5.0, 3.0]), np.array([318.0, 239.5])):  # half off the frame
        measured = own_step(flow_patch(before, edge, SIZE), after, edge, SIZE, motion)
        assert measured is None or np.isfinite(measured).all()


def test_a_step_continues_the_last_within_its_margin_only() -> None:
    last = np.array([4.0, 0.0])
    # 0.5 px plus a tenth of the last step's 4 px: 0.9 px either way.
    assert consistent_step(np.array([4.85, 0.0]), last)
    assert consistent_step(np.array([4.0, -0.85]), last)
    assert not consistent_step(np.array([4.0, 0.95]), last)
    assert not consistent_step(np.array([3.0, 0.0]), last)
    assert consistent_step(np.array([-30.0, 9.0]), None)  # nothing measured yet


def test_a_box_continues_the_last_where_its_points_land_in_it() -> None:
    center, step = np.array([150.0, 120.0]), np.array([4.0, -3.0])
    before = _frame(np.zeros(2), [(7, center, SIZE)])
    after = _frame(np.array([1.0, 1.0]), [(7, center + step, SIZE)])
    patch = flow_patch(before, center, SIZE)
    assert continued_share(patch, after, center, SIZE, center + step, SIZE) > 0.9
    # A box two widths off holds none of them.
    assert continued_share(patch, after, center, SIZE, center + [2 * SIZE[0], 0], SIZE) == 0.0
    # The target replaced by another pattern (a cut, or it left and the ground differs):
    # its points do not follow forward and back.
    replaced = _frame(np.array([1.0, 1.0]), [(8, center + step, SIZE)])
    assert continued_share(patch, replaced, center, SIZE, center + step, SIZE) < 0.5
    aid = TargetFlow()
    track = aid.start(before, center, SIZE)
    assert aid.continues(track, after, center, SIZE, center + step, SIZE) is True
    assert aid.continues(track, replaced, center, SIZE, center + step, SIZE) is False
    assert aid.continues(None, after, center, SIZE, center + step, SIZE) is None
    # A frame of another size than the window's is not followed.
    assert continued_share(patch, after[:100, :100], center, SIZE, center, SIZE) == 0.0


def _crossing_clip(frames: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A target stepping (+2.5, +1) px a frame over ground that pans (-1.5, +0.5) px a frame."""
    centers = [np.array([110.0 + 2.5 * k, 100.0 + 1.0 * k]) for k in range(frames)]
    grounds = [np.array([-1.5 * k, 0.5 * k]) for k in range(frames)]
    return [_frame(g, [(7, c, SIZE)]) for g, c in zip(grounds, centers, strict=True)], centers


def _box(center: np.ndarray) -> tuple[float, float, float, float]:
    return box_around(center, SIZE)


def test_the_flow_holds_a_target_the_untrained_network_loses(small_model_dir) -> None:
    # The test model's network is untrained: its boxes stand still or wander. The flow's track
    # stays on the target, and the box moves to it once it strays beyond the tolerance.
    frames, centers = _crossing_clip(20)
    errors = {}
    for on in (0, 1):
        tracker = Tracker(small_model_dir, constants={"target_flow": on, "lr": 0.0})
        tracker.init(frames[0], _box(centers[0]))
        boxes = [tracker.update(f).box for f in frames[1:]]
        got = np.array([(x + (w - 1) / 2, y + (h - 1) / 2) for x, y, w, h in boxes])
        errors[on] = np.hypot(*(got - np.array(centers[1:])).T)
    step = np.hypot(2.5, 1.0)  # the target's step in the frame
    assert errors[1].max() < FLOW_TOLERANCE * np.sqrt(SIZE[0] * SIZE[1]) + step
    assert errors[0].max() > 10 * step


def test_the_tracker_keeps_a_window_and_step_only_under_target_flow(small_model_dir) -> None:
    frames, centers = _crossing_clip(3)
    on = Tracker(small_model_dir, constants={"target_flow": 1})
    on.init(frames[0], _box(centers[0]))
    assert on.states[0].aids["target_flow"].step is None
    on.update(frames[1])
    np.testing.assert_allclose(on.states[0].aids["target_flow"].step, (4.0, 0.5), atol=0.1)
    off = Tracker(small_model_dir)
    off.init(frames[0], _box(centers[0]))
    off.update(frames[1])
    assert "target_flow" not in off.states[0].aids


def test_targets_tracked_together_each_follow_their_own_points(small_model_dir) -> None:
    # Two targets with their own steps over one panning ground, tracked as one batch.
    steps = [np.array([2.5, 1.0]), np.array([-2.0, 1.5])]
    starts = [np.array([90.0, 80.0]), np.array([220.0, 150.0])]
    frames = [_frame(np.array([-1.5 * k, 0.5 * k]),
                     [(7 + j, start + k * step, SIZE)
                      for j, (start, step) in enumerate(zip(starts, steps, strict=True))])
              for k in range(4)]
    tracker = Tracker(small_model_dir, constants={"target_flow": 1})
    tracker.init_many(frames[0], [_box(start) for start in starts])
    for frame in frames[1:]:
        tracker.update_many(frame)
    for state, step in zip(tracker.states, steps, strict=True):
        assert "target_flow" in state.aids and state.aids["target_flow"].step is not None
        np.testing.assert_allclose(state.aids["target_flow"].step, step - (-1.5, 0.5), atol=0.15)


def test_turning_the_flow_off_mid_track_drops_its_state(small_model_dir) -> None:
    frames, centers = _crossing_clip(3)
    on = Tracker(small_model_dir, constants={"target_flow": 1})
    on.init(frames[0], _box(centers[0]))
    on.update(frames[1])
    assert on.states[0].aids["target_flow"].step is not None
    off = Tracker(small_model_dir)
    off.states = on.states
    off.update(frames[2])
    assert "target_flow" not in off.states[0].aids


def test_a_snapshot_under_target_flow_continues_identically(small_model_dir) -> None:
    frames, centers = _crossing_clip(7)
    check_snapshot_continues(small_model_dir, {"target_flow": 1}, frames, _box(centers[0]))
