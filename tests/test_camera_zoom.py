"""The camera's zoom measured on the background, and the tracker's sizes under ``camera_zoom``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mtt_runtime.aids.background import (
    MAX_ZOOM_STEP,
    ZOOM_SIDE,
    background_motion,
    frame_zoom,
    zoom_frame,
)
from mtt_runtime.tracker import TargetState, Tracker

SCENE_WH = (320, 240)
TARGET = (140.0, 105.0, 40.0, 30.0)  # x, y, w, h: the frame's middle


def _scene(seed: int = 0, wh: tuple[int, int] = SCENE_WH) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (wh[1], wh[0], 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (5, 5), 0)


def _zoomed_about_centre(image: np.ndarray, zoom: float) -> np.ndarray:
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), 0.0, zoom)
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("zoom", [1.0, 1.06, 0.94])
def test_a_zoomed_scene_gives_its_zoom(zoom: float) -> None:
    scene = _scene()
    measured = frame_zoom(zoom_frame(scene), zoom_frame(_zoomed_about_centre(scene, zoom)), [])
    assert measured == pytest.approx(zoom, abs=2e-3)


def test_the_motion_is_the_backgrounds_shift_in_frame_pixels() -> None:
    # Measured at a quarter of the frame's size, the shift is given in the frame's pixels.
    scene = _scene(2, (1280, 720))
    shifted = cv2.warpAffine(scene, np.array([[1.0, 0.0, 6.0], [0.0, 1.0, -3.0]]), (1280, 720),
                             borderMode=cv2.BORDER_REFLECT)
    motion = background_motion(zoom_frame(scene), zoom_frame(shifted), [])
    assert motion is not None
    np.testing.assert_allclose(motion[:, 2], (6.0, -3.0), atol=0.3)
    np.testing.assert_allclose(motion[:, :2], np.eye(2), atol=5e-3)


def test_a_zoom_beyond_the_largest_step_is_no_motion() -> None:
    scene = _scene()
    zoomed = zoom_frame(_zoomed_about_centre(scene, MAX_ZOOM_STEP * 1.1))
    assert background_motion(zoom_frame(scene), zoomed, []) is None
    assert frame_zoom(zoom_frame(scene), zoomed, []) == 1.0


def test_a_large_frame_is_measured_downscaled() -> None:
    scene = _scene(1, (1280, 720))
    small = zoom_frame(scene)
    assert max(small.gray.shape) == ZOOM_SIDE and small.factor == pytest.approx(0.25)
    zoomed = zoom_frame(_zoomed_about_centre(scene, 1.05))
    assert frame_zoom(small, zoomed, []) == pytest.approx(1.05, abs=3e-3)


@pytest.mark.parametrize("wh, box", [((320, 240), (16, 24, 176, 192)),
                                     ((1280, 720), (64, 72, 704, 576))])  # measured at 1/4
def test_the_background_zooms_not_the_growing_target(wh, box) -> None:
    # A textured target grows by 1.12 while the camera zooms by 1.05. The ground is flat within
    # the target's left-out region (its flow points drop out), so the target holds more of the
    # grid's points than the textured ground beyond it: only with the target masked (in the
    # measured frame's scale) does 1.05 come out.
    rng = np.random.default_rng(5)
    noise = cv2.GaussianBlur(rng.integers(0, 256, (wh[1], wh[0], 3), dtype=np.uint8), (5, 5), 0)
    background = (128 + (noise.astype(np.float32) - 128) * 0.3).astype(np.uint8)
    x, y, w, h = box
    cx, cy = x + (w - 1) / 2.0, y + (h - 1) / 2.0
    left_out = (slice(max(0, int(cy - 0.75 * h)), int(cy + 0.75 * h) + 2),
                slice(max(0, int(cx - 0.75 * w)), int(cx + 0.75 * w) + 2))
    background[left_out] = 128
    texture = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (5, 5), 0)
    before, after = background.copy(), _zoomed_about_centre(background, 1.05)
    before[y:y + h, x:x + w] = texture
    grown = cv2.resize(texture, None, fx=1.12, fy=1.12)
    top, left = (grown.shape[0] - h) // 2, (grown.shape[1] - w) // 2
    after[y:y + h, x:x + w] = grown[top:top + h, left:left + w]
    target = (np.array([cx, cy]), np.array([w, h], float))
    a, b = zoom_frame(before), zoom_frame(after)
    assert frame_zoom(a, b, [target]) == pytest.approx(1.05, abs=3e-3)
    assert frame_zoom(a, b, []) > 1.1  # unmasked, the target's growth wins


def test_a_small_frame_with_a_large_target_is_measured_around_it() -> None:
    # A 176x144 frame whose target's left-out region (1.5 times 90x90) leaves strips about 20 px
    # wide: the grid closes up there, so the camera's zoom is still measured.
    scene = _scene(2, (176, 144))
    target = (np.array([87.5, 71.5]), np.array([90.0, 90.0]))
    zoomed = zoom_frame(_zoomed_about_centre(scene, 1.05))
    assert frame_zoom(zoom_frame(scene), zoomed, [target]) == pytest.approx(1.05, abs=3e-3)


def test_a_flat_frame_is_no_zoom() -> None:
    flat = zoom_frame(np.full((240, 320, 3), 128, np.uint8))  # no corners to follow
    assert frame_zoom(flat, flat, []) == 1.0


def test_another_frame_size_is_no_zoom() -> None:
    # A frame of another size (another video, a resize) has nothing to compare against,
    # however well textured both are.
    assert frame_zoom(zoom_frame(_scene(3)), zoom_frame(_scene(3, (300, 240))), []) == 1.0


def _zoom_clip(steps: int = 5, zoom: float = 1.03) -> list[np.ndarray]:
    scene = _scene(4)
    return [_zoomed_about_centre(scene, zoom ** k) for k in range(steps + 1)]


def _tracker(model_dir, camera_zoom: int) -> Tracker:
    # lr 0: the network's size answer is never taken, so only the camera can change a size.
    return Tracker(model_dir, constants={"camera_zoom": camera_zoom, "lr": 0.0})


def test_sizes_follow_the_cameras_zoom(small_model_dir) -> None:
    frames = _zoom_clip()
    zoomed, still = _tracker(small_model_dir, 1), _tracker(small_model_dir, 0)
    for tracker in (zoomed, still):
        tracker.init(frames[0], TARGET)
    for k, frame in enumerate(frames[1:], start=1):
        w, h = zoomed.update(frame).box[2:]
        assert (w, h) == pytest.approx((40.0 * 1.03 ** k, 30.0 * 1.03 ** k), rel=5e-3)
        assert still.update(frame).box[2:] == (40.0, 30.0)


def test_a_snapshot_under_the_zoom_continues_identically(small_model_dir) -> None:
    frames = _zoom_clip(6)
    tracker = _tracker(small_model_dir, 1)
    tracker.init(frames[0], TARGET)
    for frame in frames[1:3]:
        tracker.update(frame)
    saved = tracker.states[0].to_bytes()
    straight = [tracker.update(f).box for f in frames[3:]]
    restored = _tracker(small_model_dir, 1)
    restored.states = [TargetState.from_bytes(saved)]
    assert [restored.update(f).box for f in frames[3:]] == straight


def test_targets_restored_from_snapshots_are_measured_together(small_model_dir) -> None:
    # Each restored state holds its own copy of the same frame: it must still be measured
    # once with every target masked, as in the run that was never saved.
    frames = _zoom_clip(5)
    boxes = [TARGET, (40.0, 40.0, 60.0, 50.0), (220.0, 150.0, 50.0, 40.0)]
    tracker = _tracker(small_model_dir, 1)
    tracker.init_many(frames[0], boxes)
    tracker.update_many(frames[1])
    saved = [s.to_bytes() for s in tracker.states]
    straight = [[r.box for r in tracker.update_many(f)] for f in frames[2:]]
    restored = _tracker(small_model_dir, 1)
    restored.states = [TargetState.from_bytes(b) for b in saved]
    assert [[r.box for r in restored.update_many(f)] for f in frames[2:]] == straight


def test_a_state_without_a_zoom_frame_keeps_its_size_for_one_frame(small_model_dir) -> None:
    # A snapshot taken with the zoom off holds no frame to measure against.
    frames = _zoom_clip(2)
    off = _tracker(small_model_dir, 0)
    off.init(frames[0], TARGET)
    assert off.states[0].background is None
    on = _tracker(small_model_dir, 1)
    on.states = off.states
    assert on.update(frames[1]).box[2:] == (40.0, 30.0)
    assert on.update(frames[2]).box[2:] == pytest.approx((40.0 * 1.03, 30.0 * 1.03), rel=5e-3)
