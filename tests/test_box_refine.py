"""The box refined against the first frame's patch: where a match lies, when there is none, and
the tracker's state under ``box_refine``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from snapshot_replay import replayed_boxes

from mtt_runtime.aids.box_refine import STORE_SIDE, first_patch, match_box, refined_box
from mtt_runtime.tracker import Tracker

FRAME_WH = (320, 240)
CENTER = np.array([150.5, 110.5])  # the target's true centre, frame pixels
SIZE = np.array([48.0, 36.0])


def _texture(seed: int, wh: tuple[int, int]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (wh[1], wh[0], 3), dtype=np.uint8), (7, 7), 0)


def _frame(target_scale: float = 1.0, seed: int = 0) -> np.ndarray:
    """A low-contrast background with a strongly textured target at CENTER, SIZE * scale (the
    whole view zoomed about CENTER, so the target's scale is exact)."""
    frame = (96 + _texture(100 + seed, FRAME_WH) // 4).astype(np.uint8)
    w, h = (round(float(v)) for v in SIZE)
    x0, y0 = round(CENTER[0] - (w - 1) / 2.0), round(CENTER[1] - (h - 1) / 2.0)
    frame[y0:y0 + h, x0:x0 + w] = _texture(seed, (w, h))
    if target_scale == 1.0:
        return frame
    t = (1.0 - target_scale) * CENTER
    zoom = np.array([[target_scale, 0.0, t[0]], [0.0, target_scale, t[1]]])
    return cv2.warpAffine(frame, zoom, FRAME_WH, flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def test_the_first_patch_is_the_box_in_colour_at_its_stored_side() -> None:
    frame = _frame()
    patch = first_patch(frame, CENTER, SIZE)
    assert patch.dtype == np.uint8 and patch.shape == (STORE_SIDE * 36 // 48, STORE_SIDE, 3)
    x0, y0 = round(CENTER[0] - 23.5), round(CENTER[1] - 17.5)
    box_mean = frame[y0:y0 + 36, x0:x0 + 48].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(patch.reshape(-1, 3).mean(axis=0), box_mean, atol=1.0)


def test_a_target_of_the_same_grey_levels_in_other_colours_is_no_match() -> None:
    # Adding d * (0.587, -0.114, 0) to B, G, R leaves the grey levels (0.114 B + 0.587 G +
    # 0.299 R) as they are: a grey match would take the recoloured object for the target.
    frame = _frame()
    patch = first_patch(frame, CENTER, SIZE)
    tint = (_texture(5, FRAME_WH)[..., :1].astype(np.float64) - 128.0) * 3.0
    recoloured = np.clip(frame + tint * np.array([0.587, -0.114, 0.0]), 0, 255).round()
    recoloured = recoloured.astype(np.uint8)
    grey = cv2.cvtColor(recoloured, cv2.COLOR_BGR2GRAY).astype(int)
    assert np.abs(grey - cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)).max() <= 1
    assert match_box(recoloured, CENTER, SIZE, patch) is None
    grey_patch = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY)
    assert match_box(recoloured, CENTER, SIZE, grey_patch) is not None


def test_a_grey_patch_is_matched_in_grey() -> None:
    # Older snapshots hold the first patch in grey.
    frame = _frame()
    grey_patch = cv2.cvtColor(first_patch(frame, CENTER, SIZE), cv2.COLOR_BGR2GRAY)
    match = match_box(frame, CENTER + np.array([3.0, -2.0]), SIZE, grey_patch)
    assert match is not None
    np.testing.assert_allclose(match[0], CENTER, atol=0.75)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (4.0, -3.0), (-6.5, 2.0)])
def test_a_box_a_few_pixels_off_finds_the_target(offset) -> None:
    frame = _frame()
    patch = first_patch(frame, CENTER, SIZE)
    match = match_box(frame, CENTER + np.array(offset), SIZE, patch)
    assert match is not None
    centre, scale, peak = match
    np.testing.assert_allclose(centre, CENTER, atol=0.75)
    assert scale == 1.0 and peak > 0.95


def test_the_centre_moves_half_way_and_the_size_takes_the_matched_scale() -> None:
    patch = first_patch(_frame(), CENTER, SIZE)
    grown = _frame(target_scale=1.03)
    off = CENTER + np.array([5.0, 0.0])
    match = match_box(grown, off, SIZE * 1.03, patch)
    assert match is not None
    np.testing.assert_allclose(match[0], CENTER, atol=0.75)
    centre, size = refined_box(grown, off, SIZE * 1.03, patch)
    np.testing.assert_allclose(centre, off + 0.5 * (match[0] - off), rtol=1e-12)
    np.testing.assert_allclose(size, SIZE * 1.03 * match[1], rtol=1e-12)


@pytest.mark.parametrize("box_scale, expected", [(1.0, 1.03), (1.03 * 1.03, 1 / 1.03)])
def test_a_box_of_the_wrong_size_takes_the_targets(box_scale: float, expected: float) -> None:
    # The target grew by 3 %: a box of its first size grows, one 3 % too large shrinks.
    patch = first_patch(_frame(), CENTER, SIZE)
    match = match_box(_frame(target_scale=1.03), CENTER, SIZE * box_scale, patch)
    assert match is not None and match[1] == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("growth", [1.0, 1.03])
def test_sizes_that_do_not_scale_to_whole_pixels_still_give_exact_steps(growth: float) -> None:
    # A 19x41 box is matched at 15x32 px: scaling the template there would round its steps to
    # 0.96 / 1.01 / 1.02. A still target keeps its size, a grown one takes exactly 1.03.
    box = np.array([19.0, 41.0])
    frame = (96 + _texture(100, FRAME_WH) // 4).astype(np.uint8)
    x0, y0 = 140, 90
    frame[y0:y0 + 41, x0:x0 + 19] = _texture(7, (19, 41))
    centre = np.array([x0 + 9.0, y0 + 20.0])
    patch = first_patch(frame, centre, box)
    if growth != 1.0:
        frame = cv2.resize(frame, None, fx=growth, fy=growth, interpolation=cv2.INTER_LINEAR)
        centre = (centre + 0.5) * growth - 0.5
    match = match_box(frame, centre, box, patch)
    assert match is not None
    assert match[1] == growth
    np.testing.assert_allclose(match[0], centre, atol=0.5)


def test_another_object_is_no_match_and_the_box_stands() -> None:
    patch = first_patch(_frame(seed=0), CENTER, SIZE)
    other = _frame(seed=1)  # another texture where the target was
    assert match_box(other, CENTER, SIZE, patch) is None
    centre, size = refined_box(other, CENTER + 3.0, SIZE, patch)
    np.testing.assert_array_equal(centre, CENTER + 3.0)
    np.testing.assert_array_equal(size, SIZE)


def test_a_flat_frame_or_a_box_off_the_frame_is_no_match() -> None:
    patch = first_patch(_frame(), CENTER, SIZE)
    assert match_box(np.full((240, 320, 3), 90, np.uint8), CENTER, SIZE, patch) is None
    assert match_box(_frame(), np.array([-200.0, -200.0]), SIZE, patch) is None


def _still_clip(frames: int = 6) -> list[np.ndarray]:
    return [_frame() for _ in range(frames)]


def test_the_tracker_keeps_the_first_patch_only_under_box_refine(small_model_dir) -> None:
    box = (CENTER[0] - 23.5, CENTER[1] - 17.5, 48.0, 36.0)
    on = Tracker(small_model_dir, constants={"box_refine": 1})
    on.init(_frame(), box)
    np.testing.assert_array_equal(on.states[0].aids["box_refine"].patch,
                                  first_patch(_frame(), CENTER, SIZE))
    off = Tracker(small_model_dir)
    off.init(_frame(), box)
    assert "box_refine" not in off.states[0].aids


def test_a_snapshot_under_box_refine_continues_identically(small_model_dir) -> None:
    frames = _still_clip(7)
    box = (CENTER[0] - 29.5, CENTER[1] - 15.5, 48.0, 36.0)  # 6 px off
    straight, restored = replayed_boxes(small_model_dir, {"box_refine": 1}, frames, box)
    assert restored == straight
    plain = Tracker(small_model_dir)  # the refinement did move the boxes
    plain.init(frames[0], (CENTER[0] - 29.5, CENTER[1] - 15.5, 48.0, 36.0))
    assert [plain.update(f).box for f in frames[1:]][2:] != straight


def test_a_target_cut_by_the_frame_edge_is_still_found() -> None:
    # The neighbourhood reaches past the frame (edges replicated): the match must come back in
    # frame pixels, not in the padded patch's.
    frame = _frame()[86:, 120:]  # the target's top-left corner 7 px from the left, 7 from the top
    centre = CENTER - np.array([120.0, 86.0])
    patch = first_patch(frame, centre, SIZE)
    match = match_box(frame, centre + np.array([-4.0, -3.0]), SIZE, patch)
    assert match is not None
    np.testing.assert_allclose(match[0], centre, atol=0.75)
