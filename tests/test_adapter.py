"""The OpenCV-style adapter (mtt_runtime.frontends.opencv_adapter)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from mtt_runtime.errors import ModelError
from mtt_runtime.frontends.opencv_adapter import CvTracker, box_ok, create_tracker, to_int_box
from mtt_runtime.synthetic.clips import Clip, ClipSpec, generate_clip
from mtt_runtime.tracker import Tracker, TrackResult

FRAMES = 5  # each frame costs the full network on CPU; a few show the wiring


@pytest.fixture(scope="module")
def clip() -> Clip:
    return generate_clip(
        ClipSpec(frames=FRAMES, width=320, height=240, target_size=(40, 30), seed=3)
    )


def _init_box(clip: Clip) -> tuple[int, int, int, int]:
    # cv2 apps hand over integer boxes (from selectROI, say).
    return to_int_box(clip.boxes[0])


# -- the ok rule and rounding, directly --------------------------------------------------------


@pytest.mark.parametrize(
    ("box", "ok"),
    [
        ((10, 10, 20, 20), True),  # inside
        ((-15, -15, 20, 20), True),  # mostly outside, top-left corner still in
        ((90, 50, 20, 20), True),  # sticks out right and bottom
        ((-20, 10, 20, 20), False),  # ends exactly at x = 0: no pixel inside
        ((100, 10, 20, 20), False),  # starts at x = W
        ((10, 60, 20, 20), False),  # starts at y = H
        ((10, -30, 20, 20), False),  # above
        ((10, 10, 0, 20), False),  # empty
        ((10, 10, 20, -1), False),
        ((math.nan, 10, 20, 20), False),
        ((10, 10, math.inf, 20), False),
    ],
)
def test_ok_rule(box: tuple[float, ...], ok: bool) -> None:
    assert box_ok(box, (60, 100, 3)) is ok  # frame 100 wide, 60 high


def test_to_int_box_rounds_like_cvround() -> None:
    assert to_int_box((1.4, 1.6, 2.5, 3.5)) == (1, 2, 2, 4)  # half to even
    assert to_int_box((-0.6, math.nan, math.inf, 7.0)) == (-1, 0, 0, 7)
    assert all(type(v) is int for v in to_int_box((1.0, 2.0, 3.0, 4.0)))


# -- tracking ----------------------------------------------------------------------------------


def test_matches_tracker_rounded(model_dir: Path, clip: Clip) -> None:
    box = _init_box(clip)
    reference = Tracker(model_dir)
    reference.init(clip.frames[0], tuple(float(v) for v in box))
    expected = [reference.update(f).box for f in clip.frames[1:]]

    cv_tracker = CvTracker(model_dir)
    assert cv_tracker.init(clip.frames[0], box) is None
    assert cv_tracker.last_result is None
    for frame, want in zip(clip.frames[1:], expected, strict=True):
        ok, got = cv_tracker.update(frame)
        assert ok is True
        assert isinstance(got, tuple) and all(type(v) is int for v in got)
        assert got == to_int_box(want)
        assert isinstance(cv_tracker.last_result, TrackResult)
        assert cv_tracker.last_result.box == pytest.approx(want)
        assert math.isfinite(cv_tracker.last_result.confidence)


def test_accepts_a_tracker_and_grayscale(model_dir: Path, clip: Clip) -> None:
    tracker = Tracker(model_dir, tau=0.0)
    cv_tracker = CvTracker(tracker)
    assert cv_tracker.tracker is tracker
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in clip.frames[:2]]
    cv_tracker.init(gray[0], _init_box(clip))
    ok, box = cv_tracker.update(gray[1])
    assert ok and len(box) == 4


def test_options_go_to_a_model_folder_only(model_dir: Path) -> None:
    assert CvTracker(model_dir, tau=1.5).tracker.constants.tau == 1.5
    with pytest.raises(TypeError, match="model folder"):
        CvTracker(Tracker(model_dir), tau=1.5)


def test_misuse(model_dir: Path, clip: Clip) -> None:
    cv_tracker = CvTracker(model_dir)
    with pytest.raises(RuntimeError, match="init"):
        cv_tracker.update(clip.frames[0])
    for bad in [(400, 10, 20, 20), (10, 10, 0, 20), (10, 10, 20)]:
        with pytest.raises(ValueError):
            cv_tracker.init(clip.frames[0], bad)


def test_ok_is_false_once_the_box_leaves_the_frame(model_dir: Path, clip: Clip) -> None:
    # MT-Track's geometry keeps the centre inside the frame, so no real frame gets here; the
    # adapter must still apply the rule to whatever box the tracker reports.
    cv_tracker = CvTracker(model_dir)
    cv_tracker.init(clip.frames[0], _init_box(clip))
    outside = TrackResult((400.0, 20.0, 30.0, 30.0), 0.5, False)
    cv_tracker.tracker.update = lambda frame: outside  # type: ignore[method-assign]
    ok, box = cv_tracker.update(clip.frames[1])
    assert ok is False and box == (400, 20, 30, 30)
    assert cv_tracker.last_result is outside


def test_target_leaving_the_frame_stays_finite(model_dir: Path) -> None:
    # A bright square drifting out through the right edge, tracked from a box at the border.
    frames = []
    for i in range(4):
        frame = np.full((120, 160, 3), 90, np.uint8)
        x = 140 + 10 * i
        frame[50:62, x : x + 12] = (30, 220, 250)
        frames.append(frame)
    cv_tracker = CvTracker(model_dir)
    cv_tracker.init(frames[0], (140, 50, 12, 12))
    for frame in frames[1:]:
        ok, box = cv_tracker.update(frame)
        assert ok  # the tracker's box always keeps its centre in the frame
        assert all(math.isfinite(v) for v in cv_tracker.last_result.box)


def test_create_tracker_default_model(
    model_dir: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("MTT_HOME", str(tmp_path))
    monkeypatch.delenv("MTT_MODEL", raising=False)
    with pytest.raises(ModelError, match="no model given"):
        create_tracker()
    monkeypatch.setenv("MTT_MODEL", str(model_dir))
    assert isinstance(create_tracker(), CvTracker)
    assert create_tracker(model_dir, threads=1).tracker.engine.model_dir == model_dir
