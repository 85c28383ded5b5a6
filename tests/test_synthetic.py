"""The seeded clip generator (mtt_runtime.synthetic.clips)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mtt_runtime.errors import InputError
from mtt_runtime.frontends.video import open_source, read_boxes
from mtt_runtime.synthetic.clips import (
    CAMERA_MOTION,
    FAST_MOTION,
    ILLUMINATION_VARIATION,
    LOW_RESOLUTION,
    PARTIAL_OCCLUSION,
    SCALE_VARIATION,
    SIMILAR_OBJECT,
    Clip,
    ClipSpec,
    generate_clip,
    write_frames_folder,
    write_otb_sequence,
    write_video,
)

MAGENTA = (255, 0, 255)  # a colour the muted ground texture never produces exactly

SMALL = ClipSpec(frames=16, width=160, height=120, target_size=(24, 16), seed=1)


def _same(a: Clip, b: Clip) -> bool:
    return np.array_equal(a.boxes, b.boxes) and all(
        np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True)
    )


def _pixel_sets(box: np.ndarray) -> tuple[slice, slice, tuple[int, int, int, int]]:
    """Slices of the pixels fully inside the box, and the pixel bounds of pixels it touches."""
    x, y, w, h = box
    inside = (slice(math.ceil(y), math.floor(y + h)), slice(math.ceil(x), math.floor(x + w)))
    touched = (math.floor(x), math.floor(y), math.ceil(x + w), math.ceil(y + h))
    return inside[0], inside[1], touched


def _drawn_where_boxes_say(frames: list[np.ndarray], boxes: np.ndarray) -> bool:
    """Every pixel fully inside a box has the target colour; none more than 1 px away does."""
    for image, box in zip(frames, boxes, strict=True):
        is_target = np.all(image == MAGENTA, axis=2)
        rows, cols, (x0, y0, x1, y1) = _pixel_sets(box)
        if not is_target[rows, cols].all():
            return False
        ring = np.ones_like(is_target)
        ring[max(y0 - 1, 0) : y1 + 1, max(x0 - 1, 0) : x1 + 1] = False
        if is_target[ring].any():
            return False
    return True


def test_same_seed_gives_identical_clip() -> None:
    spec = replace(SMALL, distractor=True, camera_jitter=1.0, scale_change=0.2, occlusion=True)
    assert _same(generate_clip(spec), generate_clip(spec))


def test_different_seed_gives_different_clip() -> None:
    a, b = generate_clip(SMALL), generate_clip(replace(SMALL, seed=2))
    assert not np.array_equal(a.boxes, b.boxes)
    assert not np.array_equal(a.frames[0], b.frames[0])


def test_distractor_toggle_leaves_target_and_scene_alone() -> None:
    # Separate random streams per ingredient: an ablation changes only what it names.
    plain = generate_clip(SMALL)
    crowded = generate_clip(replace(SMALL, distractor=True))
    np.testing.assert_array_equal(plain.boxes, crowded.boxes)
    assert crowded.distractor_boxes is not None and plain.distractor_boxes is None


def test_frames_have_the_requested_shape() -> None:
    clip = generate_clip(SMALL)
    assert len(clip) == len(clip.frames) == 16
    assert clip.boxes.shape == (16, 4)
    for frame in clip.frames:
        assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize(
    "changes",
    [
        {"motion": "fast", "camera_jitter": 1.5, "scale_change": -0.4},
        {"motion": "smooth", "camera_jitter": 0.7, "camera_pan": 30.0, "scale_change": 0.5},
        {"motion": "static", "target_size": (20.5, 13.3)},
    ],
)
def test_ground_truth_is_the_drawn_rectangle(changes: dict) -> None:
    spec = replace(SMALL, frames=40, target_color=MAGENTA, **changes)
    clip = generate_clip(spec)
    assert _drawn_where_boxes_say(clip.frames, clip.boxes)
    # The check is sharp: boxes 2 px off, or 3 px too large, fail it.
    assert not _drawn_where_boxes_say(clip.frames, clip.boxes + [2, 0, 0, 0])
    assert not _drawn_where_boxes_say(clip.frames, clip.boxes + [0, -2, 0, 0])
    assert not _drawn_where_boxes_say(clip.frames, clip.boxes + [-3, -3, 6, 6])


def test_distractor_drawn_at_its_boxes_and_clear_of_target_at_start() -> None:
    spec = replace(SMALL, frames=20, distractor=True, target_color=MAGENTA)
    clip = generate_clip(spec)
    assert clip.distractor_boxes is not None
    target, other = clip.boxes[0], clip.distractor_boxes[0]
    centres = np.abs((target[:2] + target[2:] / 2) - (other[:2] + other[2:] / 2))
    assert np.any(centres >= (target[2:] + other[2:]) / 2)  # no overlap on the first frame
    rows, cols, _ = _pixel_sets(other)
    assert np.all(clip.frames[0][rows, cols] == MAGENTA)
    ratio = other[2:] / target[2:]
    assert np.all((ratio > 0.8) & (ratio < 1.2))  # similar size


def test_textured_target_stands_out_from_its_surroundings() -> None:
    clip = generate_clip(replace(SMALL, frames=10))
    for image, box in zip(clip.frames, clip.boxes, strict=True):
        rows, cols, (x0, y0, x1, y1) = _pixel_sets(box)
        inside = image[rows, cols].reshape(-1, 3).astype(float)
        around = np.ones(image.shape[:2], bool)
        around[max(y0 - 1, 0) : y1 + 1, max(x0 - 1, 0) : x1 + 1] = False
        band = np.zeros_like(around)
        band[max(y0 - 8, 0) : y1 + 8, max(x0 - 8, 0) : x1 + 8] = True
        outside = image[around & band].astype(float)
        assert np.linalg.norm(inside.mean(0) - outside.mean(0)) > 25


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("motion", ["smooth", "fast"])
def test_target_stays_in_frame(seed: int, motion: str) -> None:
    spec = ClipSpec(
        frames=300,
        width=160,
        height=120,
        target_size=(30, 20),
        motion=motion,
        scale_change=0.6,
        camera_jitter=2.0,
        seed=seed,
    )
    boxes = generate_clip(spec).boxes
    assert np.all(boxes[:, :2] >= 0)
    assert np.all(boxes[:, 0] + boxes[:, 2] <= 160)
    assert np.all(boxes[:, 1] + boxes[:, 3] <= 120)


@pytest.mark.parametrize("change", [0.3, -0.3])
def test_scale_change_is_the_total_relative_change(change: float) -> None:
    clip = generate_clip(replace(SMALL, frames=30, scale_change=change))
    sizes = clip.boxes[:, 2:]
    np.testing.assert_allclose(sizes[0], (24, 16))
    np.testing.assert_allclose(sizes[-1], np.multiply((24, 16), 1 + change))
    np.testing.assert_allclose(sizes[:, 0] / sizes[:, 1], 1.5)  # aspect ratio kept
    steps = np.diff(sizes[:, 0])
    assert np.all(steps * np.sign(change) >= 0)  # monotone
    assert SCALE_VARIATION in clip.attributes


def test_motion_kinds_move_as_named() -> None:
    def max_step(motion: str) -> float:
        spec = ClipSpec(frames=120, motion=motion, seed=3)
        boxes = generate_clip(spec).boxes
        return float(np.linalg.norm(np.diff(boxes[:, :2], axis=0), axis=1).max())

    assert max_step("static") == 0.0
    assert 0.5 < max_step("smooth") < 10.0
    assert max_step("fast") > 20.0


def test_attributes_follow_the_spec() -> None:
    # 30x20 = 600 px: above UAV123's 400 px low-resolution bound (SMALL's 24x16 is below).
    assert generate_clip(replace(SMALL, target_size=(30, 20))).attributes == []
    assert generate_clip(SMALL).attributes == [LOW_RESOLUTION]
    spec = ClipSpec(
        frames=60,
        width=320,
        height=240,
        target_size=(16, 12),
        motion="fast",
        scale_change=0.3,
        distractor=True,
        camera_jitter=1.0,
        illumination_change=0.3,
        occlusion=True,
        seed=4,
    )
    attributes = generate_clip(spec).attributes
    for name in (
        SCALE_VARIATION,
        FAST_MOTION,
        SIMILAR_OBJECT,
        CAMERA_MOTION,
        PARTIAL_OCCLUSION,
        ILLUMINATION_VARIATION,
        LOW_RESOLUTION,
    ):
        assert name in attributes


def test_occluder_covers_part_of_the_target_mid_clip() -> None:
    spec = replace(SMALL, frames=20, occlusion=True, target_color=MAGENTA)
    clip = generate_clip(spec)
    covered = []
    for image, box in zip(clip.frames, clip.boxes, strict=True):
        rows, cols, _ = _pixel_sets(box)
        covered.append(1.0 - np.all(image[rows, cols] == MAGENTA, axis=2).mean())
    assert covered[0] == 0.0 and covered[-1] == 0.0
    assert 0.1 < max(covered) < 0.9  # partial, not full


def test_illumination_ramp_darkens() -> None:
    clip = generate_clip(replace(SMALL, frames=20, illumination_change=0.5))
    first, last = clip.frames[0].mean(), clip.frames[-1].mean()
    assert last == pytest.approx(first * 0.5, rel=0.1)


def test_rendering_is_fast() -> None:
    # A per-pixel Python loop would take minutes; cv2 rendering takes well under a second.
    spec = ClipSpec(frames=300, distractor=True, camera_jitter=1.0, camera_pan=50.0, seed=0)
    start = time.perf_counter()
    generate_clip(spec)
    assert time.perf_counter() - start < 5.0


@pytest.mark.parametrize(
    "changes",
    [
        {"frames": 0},
        {"motion": "zigzag"},
        {"scale_change": -0.95},
        {"target_size": (200, 20)},
        {"camera_jitter": -1.0},
        {"seed": -1},
        {"illumination_change": 1.0},
    ],
)
def test_invalid_spec_is_rejected(changes: dict) -> None:
    with pytest.raises(InputError, match="invalid clip spec"):
        replace(SMALL, **changes)


# -- writing ---------------------------------------------------------------------------------


def test_write_otb_sequence_layout(tmp_path: Path) -> None:
    clip = generate_clip(SMALL)
    root = write_otb_sequence(clip, tmp_path / "Seq")
    names = sorted(p.name for p in (root / "img").iterdir())
    assert names == [f"{i:04d}.jpg" for i in range(1, 17)]
    lines = (root / "groundtruth_rect.txt").read_text().splitlines()
    assert len(lines) == 16 and lines[0].count(",") == 3
    with open_source(str(root)) as source:
        assert [f.index for f in source] == list(range(16))
    np.testing.assert_allclose(read_boxes(root / "groundtruth_rect.txt"), clip.boxes, atol=1e-3)


def test_writing_into_a_folder_with_frames_needs_overwrite(tmp_path: Path) -> None:
    long_clip = generate_clip(replace(SMALL, frames=20))
    short_clip = generate_clip(SMALL)
    write_frames_folder(long_clip, tmp_path)
    # Stale frames 16..19 would otherwise be read as part of the shorter clip.
    with pytest.raises(InputError, match="already holds 20 images"):
        write_frames_folder(short_clip, tmp_path)
    write_frames_folder(short_clip, tmp_path, overwrite=True)
    with open_source(str(tmp_path)) as source:
        assert source.frame_count == 16


@pytest.mark.parametrize("ext", [".mp4", ".avi"])
def test_write_video_reads_back(tmp_path: Path, ext: str) -> None:
    clip = generate_clip(SMALL)
    path = write_video(clip, tmp_path / f"clip{ext}")
    with open_source(str(path)) as source:
        assert source.frame_count == 16
        assert source.first_frame().image.shape == (120, 160, 3)


def test_write_video_bad_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        write_video(generate_clip(SMALL), tmp_path / "no" / "clip.mp4")


def _mtt_clip() -> list[str]:
    import sys

    script = Path(sys.executable).with_name("mtt-clip")
    return [str(script)] if script.is_file() else [
        sys.executable, "-c", "from mtt_runtime.synthetic.cli import clip_main; clip_main()"]


def test_mtt_clip_on_a_full_disk_keeps_nothing_new(tmp_path: Path) -> None:
    import subprocess

    from diskfull import file_size_limit

    old = tmp_path / "c.mp4"
    old.write_bytes(b"an earlier clip")
    # Room for a few frames only: OpenCV's writer then fails without a word.
    proc = subprocess.run([*_mtt_clip(), str(old), "--frames", "20"], capture_output=True,
                          text=True, timeout=120, preexec_fn=file_size_limit(4096))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"mtt-clip: error: {old}: wrote 20 frames but 0 read back (codec problem or full disk?)"
    ]
    assert list(tmp_path.iterdir()) == [old] and old.read_bytes() == b"an earlier clip"


@pytest.mark.parametrize("existing", [False, True])
def test_mtt_clip_otb_on_a_full_disk_leaves_no_partial_folder(tmp_path: Path,
                                                              existing: bool) -> None:
    import subprocess

    from diskfull import file_size_limit

    out = tmp_path / "seq"
    if existing:
        out.mkdir()
    # Room for part of the first image only: every JPEG write fails.
    proc = subprocess.run([*_mtt_clip(), str(out), "--otb", "--frames", "20"],
                          capture_output=True, text=True, timeout=120,
                          preexec_fn=file_size_limit(4096))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"mtt-clip: error: {out / 'img' / '0001.jpg'}: cannot write (File too large)"]
    assert list(tmp_path.iterdir()) == ([out] if existing else [])  # no staging left either
    assert not existing or list(out.iterdir()) == []


def test_mtt_clip_otb_writes_a_new_or_empty_folder_only(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from mtt_runtime.synthetic.cli import clip_main

    out = tmp_path / "seq"
    out.mkdir()
    result = CliRunner().invoke(clip_main, [str(out), "--otb", "--frames", "3"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "img").iterdir()) == ["0001.jpg", "0002.jpg", "0003.jpg"]
    assert len((out / "groundtruth_rect.txt").read_text().splitlines()) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    result = CliRunner().invoke(clip_main, [str(out), "--otb", "--frames", "4", "--seed", "1"])
    assert result.exit_code == 2
    assert result.stderr.splitlines() == [
        f"mtt-clip: error: {out}: folder is not empty; choose a new or empty folder"]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("name, shown", [("c1.mkv", "'.mkv'"), ("c1", "'(none)'")])
def test_mtt_clip_refuses_an_unsupported_video_name_before_generating(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, shown: str
) -> None:
    from click.testing import CliRunner

    from mtt_runtime.synthetic import cli

    def never(spec: ClipSpec) -> None:
        raise AssertionError("generated a clip it cannot write")

    monkeypatch.setattr(cli, "generate_clip", never)
    out = tmp_path / name
    result = CliRunner().invoke(cli.clip_main, [str(out), "--frames", "3"])
    assert result.exit_code == 2, result.output
    assert result.stderr.splitlines() == [
        f"mtt-clip: error: {out}: unsupported video extension {shown}; use .mp4 or .avi (or "
        "--otb for a folder of frames)"]
    assert list(tmp_path.iterdir()) == []
