"""Geometry of the torch-free runtime: every expectation is worked by hand or by an independent
formula written in the test, never by the function under test."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.crop import (
    box_to_center,
    center_to_box,
    channel_mean,
    context_size,
    crop,
    crop_into,
    crop_sides,
    pysot_center_to_box,
)
from mtt_runtime.heads import (
    SIZE_EPS,
    Selection,
    decode_heads,
    hanning_window,
    select_box,
    update_target,
)
from mtt_runtime.memory import descriptor, push_memory, roi_window, roi_windows, should_update

C = TrackingConstants()


@pytest.fixture(autouse=True)
def _no_float_warnings():
    # Overflow, division by zero and invalid operations are bugs here; underflow (a penalty of
    # exp(-huge) becoming 0) is fine.
    with np.errstate(over="raise", divide="raise", invalid="raise"), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


# ---------------------------------------------------------------------------------- constants


def test_constants_defaults_and_json_roundtrip():
    d = C.to_dict()
    assert d["search_size"] == 287 and d["feature_offset"] == 43 and d["loc_scale"] == 143.0
    assert d["tau"] == 3.0 and d["memory_length"] == 3 and d["min_size"] == 10.0
    back = TrackingConstants.from_dict(json.loads(json.dumps(d)))
    assert back == C
    assert C.search_center == 143.0


def test_constants_from_dict_missing_and_unknown_keys():
    c = TrackingConstants.from_dict({"tau": 2.5, "loc_scale": 143})
    assert c.tau == 2.5 and c.search_size == 287
    assert isinstance(c.loc_scale, float)  # JSON int for a float field is coerced
    with pytest.raises(ValueError, match="bogus"):
        TrackingConstants.from_dict({"tau": 3.0, "bogus": 1})
    with pytest.raises(ValueError):
        TrackingConstants(search_size=287.5)
    with pytest.raises(TypeError):
        TrackingConstants(tau=True)
    assert C.replace(tau=1.0).tau == 1.0 and C.tau == 3.0


# ---------------------------------------------------------------------------- boxes and sizes


def test_context_size_worked_examples():
    # w = h = 100: pad = 0.5 * 200 = 100, sqrt(200 * 200) = 200.
    assert context_size(100, 100, 0.5) == pytest.approx(200.0)
    # w = 100, h = 50: pad = 75, sqrt(175 * 125).
    assert context_size(100, 50, 0.5) == pytest.approx(math.sqrt(175 * 125))
    assert context_size(30, 20, 0.0) == pytest.approx(math.sqrt(600))
    s_z, s_x, scale_z = crop_sides(100, 100, C)
    assert s_z == pytest.approx(200.0)
    assert s_x == pytest.approx(200.0 * 287 / 127)
    assert scale_z == pytest.approx(127 / 200)


def test_the_reported_box_is_the_inverse_of_the_init_convention():
    assert box_to_center((10, 20, 30, 40)) == (24.5, 39.5, 30, 40)  # x + (w-1)/2
    assert center_to_box(24.5, 39.5, 30, 40) == (10, 20, 30, 40)  # cx - (w-1)/2
    for box in ((0.0, 0.0, 1.0, 1.0), (3.25, 7.5, 17.0, 9.5)):
        assert center_to_box(*box_to_center(box)) == box
    assert pysot_center_to_box(24.5, 39.5, 30, 40) == (9.5, 19.5, 30, 40)  # cx - w/2


# -------------------------------------------------------------------------------------- crops


def test_channel_mean():
    frame = np.zeros((2, 2, 3), np.uint8)
    frame[..., 0] = [[0, 1], [2, 3]]
    frame[..., 1] = 7
    frame[1, 1, 2] = 1
    np.testing.assert_allclose(channel_mean(frame), [1.5, 7.0, 0.25])


def test_crop_bright_pixel_lands_on_crop_centre():
    frame = np.full((200, 300, 3), 5, np.uint8)
    frame[100, 150] = (10, 20, 30)  # row y=100, column x=150
    out = crop(frame, (150.0, 100.0), 287, 287, (1.0, 2.0, 3.0))
    assert out.shape == (3, 287, 287) and out.dtype == np.float32
    np.testing.assert_array_equal(out[:, 143, 143], [10, 20, 30])
    # Scale 1, integer centre: every other in-frame pixel is the background, untouched.
    assert out[0, 143, 142] == 5 and out[0, 142, 143] == 5 and out[0, 144, 144] == 5
    assert (out[0] == 10).sum() == 1


def test_crop_follows_the_affine_map_on_a_gradient():
    # Channel 0 holds x, channel 1 holds y: bilinear sampling of a linear ramp returns the
    # sample coordinate itself, so crop pixel u must read cx + (u - 143) * side / 287.
    h, w = 120, 200
    frame = np.zeros((h, w, 3), np.uint8)
    frame[..., 0] = np.arange(w)[None, :]
    frame[..., 1] = np.arange(h)[:, None]
    frame[..., 2] = 9
    cx, cy = 100.0, 60.0
    for side in (143.5, 287.0, 574.0):  # scale 0.5, 1, 2: sample positions on a 1/2 grid
        out = crop(frame, (cx, cy), side, 287, (0.0, 0.0, 0.0))
        scale = side / 287
        u = np.arange(287)
        xs = cx + (u - 143) * scale
        ys = cy + (u - 143) * scale
        inside_x = (xs >= 0) & (xs <= w - 1)
        inside_y = (ys >= 0) & (ys <= h - 1)
        np.testing.assert_allclose(out[0, 143, inside_x], xs[inside_x], atol=1e-4)
        np.testing.assert_allclose(out[1, inside_y, 143], ys[inside_y], atol=1e-4)
        assert out[0, 143, 143] == cx and out[1, 143, 143] == cy
        np.testing.assert_array_equal(out[2, 143, inside_x], 9)


def test_crop_outside_is_filled_with_the_exact_mean():
    frame = np.zeros((2, 2, 3), np.uint8)
    frame[1, 1] = (1, 2, 3)
    fill = frame.reshape(-1, 3).astype(np.float64).mean(axis=0)  # (0.25, 0.5, 0.75): fractional
    out = crop(frame, (0.5, 0.5), 287, 287, fill)  # scale 1; frame covers crop 142.5..144.5
    # Far from the frame: the fill itself, not rounded to an integer.
    np.testing.assert_allclose(out[:, 0, 0], fill, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out[:, 280, 10], fill, rtol=0, atol=1e-6)
    # Crop pixel (v, u) = (144, 144) samples frame (1.5, 1.5): halfway between frame pixel
    # (1, 1) and the outside fill in both axes, so 1/4 pixel and 3/4 fill.
    expected = 0.25 * (np.array([1, 2, 3]) + 3 * fill)
    np.testing.assert_allclose(out[:, 144, 144], expected, atol=1e-5)


def test_crop_entirely_outside_frame_is_all_fill():
    frame = np.full((50, 50, 3), 200, np.uint8)
    out = crop(frame, (1000.0, -1000.0), 100, 287, (1.5, 2.5, 3.5))
    for ch, v in enumerate((1.5, 2.5, 3.5)):
        np.testing.assert_array_equal(out[ch], np.float32(v))


def test_crop_into_uses_buffer_and_matches_float_frame():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (90, 130, 3), dtype=np.uint8)
    buf = np.empty((3, 127, 127), np.float32)
    work = np.empty((127, 127, 3), np.float32)
    res = crop_into(frame, (60.3, 41.7), 151.2, 127, (10.0, 20.0, 30.0), buf, work)
    assert res is buf
    # The sub-region optimisation must not change anything versus a float copy of the frame.
    ref = crop(frame.astype(np.float32), (60.3, 41.7), 151.2, 127, (10.0, 20.0, 30.0))
    np.testing.assert_allclose(buf, ref, atol=1e-4)
    with pytest.raises(ValueError):
        crop_into(frame, (0, 0), 10, 127, (0, 0, 0), np.empty((3, 127, 127), np.float64))
    with pytest.raises(ValueError):
        crop(frame, (float("nan"), 0), 10, 127, (0, 0, 0))


# ---------------------------------------------------------------------------------- decoding


def test_hanning_window():
    np.testing.assert_allclose(hanning_window(3), [[0, 0, 0], [0, 1, 0], [0, 0, 0]], atol=1e-12)
    hw = hanning_window(5)  # np.hanning(5) = [0, .5, 1, .5, 0]
    assert hw[1, 1] == pytest.approx(0.25) and hw[2, 1] == pytest.approx(0.5)
    assert hanning_window(11)[5, 5] == pytest.approx(1.0)


def _heads(n: int = 1, s: int = 11):
    return (
        np.zeros((n, 2, s, s), np.float32),
        np.zeros((n, 1, s, s), np.float32),
        np.zeros((n, 4, s, s), np.float32),
    )


def test_decode_score_is_softmax_fg_plus_quality_over_two():
    cls, quality, loc = _heads(2)
    score, _ = decode_heads(cls, quality, loc, C)
    np.testing.assert_allclose(score, 0.25)  # (0.5 + 0) / 2
    cls[0, 1, 3, 4] = math.log(3.0)  # softmax([0, ln 3]) = [1/4, 3/4]
    quality[0, 0, 3, 4] = 2.0
    cls[1, 0, 0, 0], cls[1, 1, 0, 0] = 1000.0, -1000.0  # fg probability 0, no overflow
    cls[1, 1, 1, 1] = 1000.0  # fg probability 1
    quality[1, 0, 1, 1] = -0.5
    score, _ = decode_heads(cls, quality, loc, C)
    assert score.shape == (2, 11, 11)
    assert score[0, 3, 4] == pytest.approx((0.75 + 2.0) / 2, abs=1e-6)
    assert score[1, 0, 0] == pytest.approx(0.0, abs=1e-12)
    assert score[1, 1, 1] == pytest.approx((1.0 - 0.5) / 2)
    assert score[0, 0, 0] == pytest.approx(0.25) and score[1, 5, 5] == pytest.approx(0.25)


def test_decode_boxes_cell_positions_and_one_hand_built_box():
    cls, quality, loc = _heads()
    row, col = 2, 7
    loc[0, :, row, col] = np.tanh([0.5, 1.0, 0.25, 0.75])  # l, r, t, b = 71.5, 143, 35.75, 107.25
    _, boxes = decode_heads(cls, quality, loc, C)
    assert boxes.shape == (1, 4, 11, 11)
    # loc = 0 elsewhere: zero-size box centred on the cell at (16i - 80, 16j - 80).
    assert boxes[0, 0, 4, 0] == -80 and boxes[0, 1, 4, 0] == -16
    assert boxes[0, 0, 5, 5] == 0 and boxes[0, 1, 5, 5] == 0
    assert boxes[0, 0, 0, 10] == 80 and boxes[0, 1, 10, 0] == 80
    assert boxes[0, 2, 0, 0] == 0 and boxes[0, 3, 0, 0] == 0
    # Cell (row 2, col 7) sits at (32, -48); w = 71.5 + 143, h = 35.75 + 107.25;
    # x = 32 - 71.5 + w/2 = 67.75, y = -48 - 35.75 + h/2 = -12.25.
    np.testing.assert_allclose(
        boxes[0, :, row, col], [67.75, -12.25, 214.5, 143.0], atol=1e-4
    )


def test_decode_clips_loc_before_atanh():
    cls, quality, loc = _heads()
    loc[0, 0, 0, 0] = 1.0  # atanh(1) = inf without the clip
    loc[0, 1, 0, 0] = -5.0
    _, boxes = decode_heads(cls, quality, loc, C)
    edge = 0.5 * math.log(1.99 / 0.01) * 143  # atanh(0.99) * 143
    assert boxes[0, 2, 0, 0] == pytest.approx(edge - edge)  # l = +edge, r = -edge
    assert boxes[0, 0, 0, 0] == pytest.approx(-80 - edge)  # x = cellx - l + w/2
    assert np.all(np.isfinite(boxes))


# ------------------------------------------------------------------------------ box selection


def _uniform_boxes(w: float, h: float, s: int = 11) -> np.ndarray:
    boxes = np.zeros((4, s, s))
    boxes[0] = 16 * np.arange(s)[None, :] - 80
    boxes[1] = 16 * np.arange(s)[:, None] - 80
    boxes[2], boxes[3] = w, h
    return boxes


def test_penalty_is_one_when_size_and_ratio_are_unchanged():
    win = hanning_window(11)
    # Target 50x100 frame pixels at scale 0.5 is 25x50 crop pixels; every cell decodes that.
    sel = select_box(np.full((11, 11), 0.8), _uniform_boxes(25, 50), (50, 100), 0.5, win, C)
    assert sel.penalty == pytest.approx(1.0)
    assert (sel.row, sel.col) == (5, 5)  # uniform score: the window's peak
    assert (sel.dx, sel.dy, sel.w, sel.h) == (0, 0, 25, 50)
    assert sel.confidence == pytest.approx(0.8)
    assert sel.lr == pytest.approx(0.8 * 0.3148)
    assert sel.pscore == pytest.approx(0.8 * (1 - 0.43985) + 0.43985)


def test_penalty_worked_example():
    win = np.zeros((11, 11))
    boxes = _uniform_boxes(40, 40)
    boxes[2, 3, 3] = 80  # a 80x40 box where the target is 40x40 (scale 1)
    score = np.full((11, 11), 0.1)
    score[3, 3] = 0.9
    sel = select_box(score, boxes, (40, 40), 1.0, win, C)
    assert (sel.row, sel.col) == (3, 3)
    # sz(80, 40): p = 60, sqrt(140 * 100); sz(40, 40) = 80. Ratio change: 1 / (80/40) -> 2.
    s_c = math.sqrt(140 * 100) / 80
    r_c = 2.0
    expected = math.exp(-(r_c * s_c - 1) * 0.0595)
    assert sel.penalty == pytest.approx(expected)
    assert sel.lr == pytest.approx(expected * 0.9 * 0.3148)


def test_window_preference_and_first_max_on_ties():
    win = hanning_window(11)
    score = np.full((11, 11), 0.5)
    score[0, 0] = 0.6  # better raw score, but the window is zero at the corner
    boxes = _uniform_boxes(20, 20)
    sel = select_box(score, boxes, (20, 20), 1.0, win, C)
    assert (sel.row, sel.col) == (5, 5)
    no_window = C.replace(window_influence=0.0)
    assert (select_box(score, boxes, (20, 20), 1.0, win, no_window).row) == 0
    tie = np.zeros((11, 11))
    tie[7, 1] = tie[2, 3] = tie[2, 9] = 1.0
    sel = select_box(tie, boxes, (20, 20), 1.0, win, no_window)
    assert (sel.row, sel.col) == (2, 3)  # first in C (row-major) order


def test_lr_is_clipped_to_unit_interval():
    win = hanning_window(11)
    boxes = _uniform_boxes(20, 20)
    huge = np.zeros((11, 11))
    huge[5, 5] = 1000.0  # a raw quality logit can push penalty * score * lr0 past 1
    assert select_box(huge, boxes, (20, 20), 1.0, win, C).lr == 1.0
    negative = np.full((11, 11), -2.0)
    assert select_box(negative, boxes, (20, 20), 1.0, win, C).lr == 0.0


def test_degenerate_decoded_sizes_never_give_nan():
    win = hanning_window(11)
    boxes = _uniform_boxes(0.0, 0.0)
    boxes[2, ::2] = -50.0  # negative widths from atanh of negative loc
    boxes[3, 1::3] = -1e6
    score = np.full((11, 11), 0.7)
    score[4, 4] = np.nan  # a NaN cell must not win the argmax either
    sel = select_box(score, boxes, (30, 30), 0.8, win, C)
    values = [sel.confidence, sel.dx, sel.dy, sel.w, sel.h, sel.lr, sel.penalty, sel.pscore]
    assert all(math.isfinite(v) for v in values)
    assert (sel.row, sel.col) != (4, 4)
    assert sel.w >= SIZE_EPS and sel.h >= SIZE_EPS
    (cx, cy), (w, h) = update_target((100, 100), (30, 30), sel, 0.8, (640, 480), C)
    assert all(math.isfinite(v) for v in (cx, cy, w, h)) and w >= 10 and h >= 10


# ------------------------------------------------------------------------------ state update


def _sel(dx=0.0, dy=0.0, w=20.0, h=20.0, lr=0.5) -> Selection:
    return Selection(row=5, col=5, confidence=1.0, dx=dx, dy=dy, w=w, h=h, lr=lr,
                     penalty=1.0, pscore=1.0)


def test_update_target_moves_and_blends():
    (cx, cy), (w, h) = update_target(
        (100.0, 100.0), (40.0, 20.0), _sel(dx=10, dy=-5, w=60, h=30, lr=0.5), 0.5, (640, 480), C
    )
    # centre + (10, -5) / 0.5; size 0.5 * (40, 20) + 0.5 * (60, 30) / 0.5.
    assert (cx, cy) == pytest.approx((120.0, 90.0))
    assert (w, h) == pytest.approx((80.0, 40.0))


def test_update_target_clips_centre_and_sides():
    (cx, cy), (w, h) = update_target(
        (630.0, 5.0), (600.0, 8.0), _sel(dx=100, dy=-100, w=5000, h=0.001, lr=1.0), 1.0,
        (640, 480), C,
    )
    assert (cx, cy) == (640.0, 0.0)  # clipped to [0, W] x [0, H]
    assert (w, h) == (640.0, 10.0)  # each side to [min_size, frame side]
    # A target already far outside the frame comes back onto the border.
    (cx, cy), _ = update_target((-50.0, 1000.0), (20.0, 20.0), _sel(lr=0.0), 1.0, (640, 480), C)
    assert (cx, cy) == (0.0, 480.0)
    # A frame side below min_size: min_size wins (pysot's max(10, min(h, H))).
    _, (w, h) = update_target((5.0, 4.0), (20.0, 20.0), _sel(lr=0.0), 1.0, (640, 8), C)
    assert (w, h) == (20.0, 10.0)


def test_update_target_never_yields_nan():
    nan = float("nan")
    (cx, cy), (w, h) = update_target(
        (100.0, 200.0), (30.0, 40.0), _sel(dx=nan, dy=float("inf"), w=nan, h=-nan, lr=0.5),
        1.0, (640, 480), C,
    )
    assert (cx, cy) == (100.0, 200.0) and (w, h) == (30.0, 40.0)
    (cx, cy), (w, h) = update_target((nan, nan), (nan, 5.0), _sel(lr=0.0), 1.0, (640, 480), C)
    assert all(math.isfinite(v) for v in (cx, cy, w, h)) and w >= 10 and h >= 10
    with pytest.raises(ValueError):
        update_target((1.0, 1.0), (20.0, 20.0), _sel(), 0.0, (640, 480), C)


# ------------------------------------------------------------------------- region of interest


@pytest.fixture
def feat() -> np.ndarray:
    return np.random.default_rng(1).standard_normal((4, 26, 26)).astype(np.float32)


def test_roi_at_crop_centre_is_the_exact_slice(feat):
    out = roi_window(feat, (143.0, 143.0), C)
    assert out.shape == (4, 6, 6) and out.dtype == np.float32
    np.testing.assert_array_equal(out, feat[:, 10:16, 10:16])
    # One cell right (x + 8) and two up (y - 16): columns 11..16, rows 8..13.
    np.testing.assert_array_equal(roi_window(feat, (151.0, 127.0), C), feat[:, 8:14, 11:17])


def test_roi_half_cell_offsets_average_the_neighbours(feat):
    # x + 4 px = half a cell: each sample is the mean of two horizontal neighbours.
    expected = 0.5 * (feat[:, 10:16, 10:16] + feat[:, 10:16, 11:17])
    np.testing.assert_allclose(roi_window(feat, (147.0, 143.0), C), expected, atol=1e-6)
    expected = 0.25 * (
        feat[:, 10:16, 10:16]
        + feat[:, 10:16, 11:17]
        + feat[:, 11:17, 10:16]
        + feat[:, 11:17, 11:17]
    )
    np.testing.assert_allclose(roi_window(feat, (147.0, 147.0), C), expected, atol=1e-6)
    # A quarter cell (2 px) up: 0.75 of the row itself, 0.25 of the row above.
    expected = 0.75 * feat[:, 10:16, 10:16] + 0.25 * feat[:, 9:15, 10:16]
    np.testing.assert_allclose(roi_window(feat, (143.0, 141.0), C), expected, atol=1e-6)


def test_roi_is_zero_padded_at_the_edge(feat):
    # cx = 39: first column coordinate (39 - 43)/8 - 2.5 = -3, so columns -3..2.
    out = roi_window(feat, (39.0, 143.0), C)
    np.testing.assert_array_equal(out[:, :, :3], 0.0)
    np.testing.assert_array_equal(out[:, :, 3:], feat[:, 10:16, 0:3])
    # cx = 59: columns -0.5 .. 4.5; the sample at -0.5 sees half of column 0 and a zero.
    out = roi_window(feat, (59.0, 143.0), C)
    np.testing.assert_allclose(out[:, :, 0], 0.5 * feat[:, 10:16, 0], atol=1e-6)
    np.testing.assert_allclose(out[:, :, 1], 0.5 * (feat[:, 10:16, 0] + feat[:, 10:16, 1]),
                               atol=1e-6)
    # Bottom-right edge: rows/columns 21..26 with 26 off the map.
    out = roi_window(feat, (143.0 + 8 * 11, 143.0 + 8 * 11), C)
    np.testing.assert_array_equal(out[:, :5, :5], feat[:, 21:26, 21:26])
    np.testing.assert_array_equal(out[:, 5, :], 0.0)
    np.testing.assert_array_equal(out[:, :, 5], 0.0)
    np.testing.assert_array_equal(roi_window(feat, (-1e4, 5e3), C), 0.0)


def test_roi_windows_batched_matches_per_target_slices(feat):
    feats = np.stack([feat, -2 * feat])
    out = roi_windows(feats, np.array([[143.0, 143.0], [135.0, 159.0]]), C)
    assert out.shape == (2, 4, 6, 6)
    np.testing.assert_array_equal(out[0], feat[:, 10:16, 10:16])
    np.testing.assert_array_equal(out[1], -2 * feat[:, 12:18, 9:15])  # x - 8, y + 16


def test_descriptor_is_global_average():
    win = np.zeros((2, 3, 6, 6), np.float32)
    win[:] = np.arange(36, dtype=np.float32).reshape(6, 6)
    win += 100 * np.arange(3, dtype=np.float32)[None, :, None, None]
    win[1] *= -1
    d = descriptor(win)
    assert d.shape == (2, 3) and d.dtype == np.float32
    np.testing.assert_allclose(d[0], [17.5, 117.5, 217.5])  # mean of 0..35 is 17.5
    np.testing.assert_allclose(d[1], [-17.5, -117.5, -217.5])


# ------------------------------------------------------------------------------- the tau rule


def test_push_memory_pops_oldest_only_where_masked():
    memory = np.arange(3 * 3 * 2, dtype=np.float32).reshape(3, 3, 2)
    before = memory.copy()
    new = np.array([[-1, -2], [-3, -4], [-5, -6]], np.float32)
    out = push_memory(memory, new, np.array([True, False, True]))
    np.testing.assert_array_equal(memory, before)  # input untouched
    np.testing.assert_array_equal(out[0], [[2, 3], [4, 5], [-1, -2]])
    np.testing.assert_array_equal(out[1], before[1])
    np.testing.assert_array_equal(out[2], [[14, 15], [16, 17], [-5, -6]])


def test_should_update_is_strict():
    assert should_update(3.0, 3.0) is False
    assert should_update(3.0001, 3.0) is True
    assert should_update(float("nan"), 3.0) is False
    np.testing.assert_array_equal(should_update(np.array([2.0, 3.0, 3.5]), 3.0), [0, 0, 1])
