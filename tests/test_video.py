"""Frame sources, box parsing and video writing (mtt_runtime.frontends.video)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.video import (
    Frame,
    FrameSource,
    check_box_in_frame,
    open_source,
    open_writer,
    parse_box,
    read_boxes,
)
from mtt_runtime.synthetic.clips import (
    Clip,
    ClipSpec,
    generate_clip,
    write_frames_folder,
    write_otb_sequence,
    write_video,
)

FRAMES, WIDTH, HEIGHT = 12, 160, 120


@pytest.fixture(scope="module")
def clip() -> Clip:
    # Fast motion and a panning camera make consecutive frames clearly different, so frame
    # order can be checked even after lossy compression.
    spec = ClipSpec(
        frames=FRAMES,
        width=WIDTH,
        height=HEIGHT,
        target_size=(24, 16),
        motion="fast",
        camera_pan=40.0,
        seed=7,
    )
    return generate_clip(spec)


class Collector:
    """An on_bad_frame callback that records what it is told."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, str]] = []

    def __call__(self, index: int, reason: str) -> None:
        self.calls.append((index, reason))


def _closest(image: np.ndarray, frames: list[np.ndarray]) -> int:
    errors = [np.abs(image.astype(np.int16) - f.astype(np.int16)).mean() for f in frames]
    return int(np.argmin(errors))


# -- reading ---------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".mp4", ".avi"])
def test_video_file_yields_all_frames_in_order(tmp_path: Path, clip: Clip, ext: str) -> None:
    path = write_video(clip, tmp_path / f"clip{ext}", fps=25)
    with open_source(str(path)) as source:
        assert isinstance(source, FrameSource)
        assert source.kind == "video"
        assert source.name == "clip"
        assert source.frame_count == FRAMES
        assert source.fps == pytest.approx(25.0)
        frames = list(source)
    assert [f.index for f in frames] == list(range(FRAMES))
    for frame in frames:
        assert frame.image.shape == (HEIGHT, WIDTH, 3)
        assert frame.image.dtype == np.uint8
        # Lossy codec: frame i must still be closer to clip frame i than to any other.
        assert _closest(frame.image, clip.frames) == frame.index


def test_folder_yields_exact_frames_in_order(tmp_path: Path, clip: Clip) -> None:
    folder = write_frames_folder(clip, tmp_path / "frames")
    with open_source(str(folder)) as source:
        assert source.kind == "folder"
        assert source.frame_count == FRAMES
        assert source.fps == 30.0
        frames = list(source)
    assert [f.index for f in frames] == list(range(FRAMES))
    for frame, expected in zip(frames, clip.frames, strict=True):
        np.testing.assert_array_equal(frame.image, expected)  # PNG is lossless


def test_folder_order_is_natural_not_lexicographic(tmp_path: Path) -> None:
    # 1, 2, 10 as file names: string order would put 10 before 2.
    for value in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"{value}.png"), np.full((8, 8, 3), value, np.uint8))
    with open_source(str(tmp_path)) as source:
        values = [int(f.image[0, 0, 0]) for f in source]
    assert values == [1, 2, 10]


def test_otb_sequence_folder_reads_img_and_groundtruth(tmp_path: Path, clip: Clip) -> None:
    root = write_otb_sequence(clip, tmp_path / "Car1")
    with open_source(str(root)) as source:
        assert source.name == "Car1"  # the sequence, not "img"
        frames = list(source)
    assert len(frames) == FRAMES
    assert frames[0].image.shape == (HEIGHT, WIDTH, 3)
    boxes = read_boxes(root / "groundtruth_rect.txt")
    np.testing.assert_allclose(boxes, clip.boxes, atol=1e-3)


@pytest.mark.parametrize("kind", ["video", "folder"])
def test_first_frame_does_not_consume(tmp_path: Path, clip: Clip, kind: str) -> None:
    if kind == "video":
        spec = str(write_video(clip, tmp_path / "clip.avi"))
    else:
        spec = str(write_frames_folder(clip, tmp_path / "frames"))
    with open_source(spec) as source:
        first = source.first_frame()
        assert first.index == 0
        assert source.first_frame() is first  # cached, not a second read
        frames = list(source)
    assert len(frames) == FRAMES
    assert frames[0].index == 0
    np.testing.assert_array_equal(frames[0].image, first.image)
    assert frames[1].index == 1


def test_iterating_again_starts_over(tmp_path: Path, clip: Clip) -> None:
    with open_source(str(write_video(clip, tmp_path / "clip.mp4"))) as source:
        for frame in source:
            if frame.index == 3:
                break  # abandoning an iteration half-way must not break the next one
        again = [f.index for f in source]
    assert again == list(range(FRAMES))


def test_corrupt_image_mid_folder_is_reported_and_skipped(tmp_path: Path, clip: Clip) -> None:
    folder = write_frames_folder(clip, tmp_path / "frames")
    (folder / "00005.png").write_bytes(b"definitely not a PNG")
    (folder / "00008.png").write_bytes(b"")
    bad = Collector()
    with open_source(str(folder), on_bad_frame=bad) as source:
        indices = [f.index for f in source]
    assert indices == [i for i in range(FRAMES) if i not in (5, 8)]
    assert [i for i, _ in bad.calls] == [5, 8]
    assert "00005.png" in bad.calls[0][1] and "decod" in bad.calls[0][1]
    assert "empty" in bad.calls[1][1]


def test_corrupt_leading_image_is_skipped_by_first_frame(tmp_path: Path, clip: Clip) -> None:
    folder = write_frames_folder(clip, tmp_path / "frames")
    (folder / "00000.png").write_bytes(b"garbage")
    bad = Collector()
    with open_source(str(folder), on_bad_frame=bad) as source:
        assert source.first_frame().index == 1
        indices = [f.index for f in source]
    assert indices == list(range(1, FRAMES))
    assert [i for i, _ in bad.calls] == [0]  # reported once, not again by iteration


def test_image_of_another_size_mid_folder_is_skipped(tmp_path: Path, clip: Clip) -> None:
    folder = write_frames_folder(clip, tmp_path / "frames")
    cv2.imwrite(str(folder / "00004.png"), np.zeros((50, 70, 3), np.uint8))
    bad = Collector()
    with open_source(str(folder), on_bad_frame=bad) as source:
        indices = [f.index for f in source]
    assert 4 not in indices and len(indices) == FRAMES - 1
    assert bad.calls[0][0] == 4 and "70x50" in bad.calls[0][1]


def test_default_callback_warns_on_stderr(
    tmp_path: Path, clip: Clip, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = write_frames_folder(clip, tmp_path / "frames")
    (folder / "00003.png").write_bytes(b"broken")
    with open_source(str(folder)) as source:
        assert len(list(source)) == FRAMES - 1
    err = capsys.readouterr().err
    assert "warning" in err and "frame 3" in err and len(err.strip().splitlines()) == 1


def test_grayscale_images_become_bgr(tmp_path: Path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:04d}.jpg"), np.full((20, 30), 100 + i, np.uint8))
    with open_source(str(tmp_path)) as source:
        frames = list(source)
    assert all(f.image.shape == (20, 30, 3) for f in frames)


def _corrupt_mjpeg_frames(path: Path, *frames: int) -> None:
    """Zero the JPEG payload of some frames of an MJPG .avi, leaving the container intact."""
    data = bytearray(path.read_bytes())
    # Frame chunks are "00dc" + little-endian size + a JPEG (starting FF D8); other "00dc"
    # occurrences (index entries) are not followed by a JPEG.
    chunks = []
    start = 0
    while (pos := data.find(b"00dc", start)) >= 0:
        if data[pos + 8 : pos + 10] == b"\xff\xd8":
            chunks.append(pos)
        start = pos + 4
    assert len(chunks) == FRAMES
    for frame in frames:
        size = int.from_bytes(data[chunks[frame] + 4 : chunks[frame] + 8], "little")
        data[chunks[frame] + 8 : chunks[frame] + 8 + size] = bytes(size)
    path.write_bytes(bytes(data))


def test_undecodable_frame_mid_video_is_reported_and_skipped(tmp_path: Path, clip: Clip) -> None:
    path = write_video(clip, tmp_path / "clip.avi")
    _corrupt_mjpeg_frames(path, 4)
    bad = Collector()
    with open_source(str(path), on_bad_frame=bad) as source:
        frames = list(source)
    # Indices keep counting source positions, so frames stay aligned with ground truth.
    assert [f.index for f in frames] == [i for i in range(FRAMES) if i != 4]
    assert [i for i, _ in bad.calls] == [4]
    for frame in frames:
        assert _closest(frame.image, clip.frames) == frame.index


# -- errors ----------------------------------------------------------------------------------


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        open_source(str(tmp_path / "nope.mp4"))


def test_text_file_renamed_mp4(tmp_path: Path) -> None:
    path = tmp_path / "notes.mp4"
    path.write_text("these are not the frames you are looking for\n" * 20)
    with pytest.raises(InputError, match="not a video") as info:
        open_source(str(path))
    assert "\n" not in str(info.value)


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mp4"
    path.touch()
    with pytest.raises(InputError, match="empty"):
        open_source(str(path))


def test_video_with_zero_frames(tmp_path: Path) -> None:
    # An .avi written with no frames is a valid container that holds nothing.
    with open_writer(tmp_path / "none.avi", 30, (WIDTH, HEIGHT)):
        pass
    with pytest.raises(InputError, match="no frames"):
        open_source(str(tmp_path / "none.avi"))


def test_mp4_with_zero_frames(tmp_path: Path) -> None:
    # An .mp4 written with no frames lacks its index: unreadable, and said so.
    with open_writer(tmp_path / "none.mp4", 30, (WIDTH, HEIGHT)):
        pass
    with pytest.raises(InputError, match="none.mp4"):
        open_source(str(tmp_path / "none.mp4"))


def test_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("no images here")
    with pytest.raises(InputError, match="no images"):
        open_source(str(tmp_path))


def test_folder_of_only_corrupt_images(tmp_path: Path) -> None:
    for i in range(3):
        (tmp_path / f"{i:04d}.jpg").write_bytes(b"junk")
    with pytest.raises(InputError, match="none of the 3 images"):
        open_source(str(tmp_path), on_bad_frame=Collector())


def test_unavailable_camera() -> None:
    with pytest.raises(InputError, match="camera 97"):
        open_source("97")


def test_empty_spec() -> None:
    with pytest.raises(InputError, match="no video source"):
        open_source("  ")


def test_input_error_is_an_mtt_error() -> None:
    assert issubclass(InputError, MttError)


# -- boxes -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    ["10,20,30,40", "10, 20, 30, 40", "10\t20\t30\t40", "10 20 30 40", " 10 ,20,30 , 40\n"],
)
def test_parse_box_accepts_separators(text: str) -> None:
    assert parse_box(text) == (10.0, 20.0, 30.0, 40.0)


def test_parse_box_keeps_fractions_and_negative_position() -> None:
    assert parse_box("-3.5,2.25,10.5,1e1") == (-3.5, 2.25, 10.5, 10.0)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("10,20,30", "4 numbers"),
        ("10,20,30,40,50", "4 numbers"),
        ("", "4 numbers"),
        ("a,20,30,40", "not a number"),
        ("1_0,20,30,40", "not a number"),  # float() reads it as 10
        ("10,,30,40", "empty"),
        ("nan,20,30,40", "finite"),
        ("10,20,inf,40", "finite"),
        ("10,20,0,40", "positive"),
        ("10,20,30,-1", "positive"),
    ],
)
def test_parse_box_rejects(text: str, problem: str) -> None:
    with pytest.raises(InputError, match=problem):
        parse_box(text)


@pytest.mark.parametrize("box", [(0, 0, 10, 10), (150, 110, 20, 20), (-5, -5, 10, 10)])
def test_box_overlapping_frame_is_accepted(box: tuple[float, float, float, float]) -> None:
    check_box_in_frame(box, (HEIGHT, WIDTH, 3))


@pytest.mark.parametrize(
    "box", [(160, 10, 5, 5), (10, 120, 5, 5), (-5, 10, 5, 5), (10, -20, 5, 20), (500, 500, 9, 9)]
)
def test_box_outside_frame_is_rejected(box: tuple[float, float, float, float]) -> None:
    with pytest.raises(InputError, match="outside the 160x120 frame"):
        check_box_in_frame(box, (HEIGHT, WIDTH, 3))


def test_box_with_nan_is_rejected_by_frame_check() -> None:
    with pytest.raises(InputError, match="invalid box"):
        check_box_in_frame((float("nan"), 0, 5, 5), (HEIGHT, WIDTH))


def test_read_boxes_keeps_nan_rows(tmp_path: Path) -> None:
    path = tmp_path / "gt.txt"
    path.write_text("1,2,3,4\nNaN,NaN,NaN,NaN\n5\t6\t7\t8\n9 10 11 12\n\n")
    boxes = read_boxes(path)
    assert boxes.shape == (4, 4)
    np.testing.assert_array_equal(boxes[0], [1, 2, 3, 4])
    assert np.isnan(boxes[1]).all()
    np.testing.assert_array_equal(boxes[2:], [[5, 6, 7, 8], [9, 10, 11, 12]])


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("1,2,3,4\n1,2,3\n", ":2: expected x,y,w,h"),
        ("1,2,3,4\n\n5,6,7,8\n", ":2: expected x,y,w,h, got empty line"),
        ("1,2,x,4\n", ":1: not a number"),
        ("1,2,3_0,4\n", ":1: not a number"),
        ("", "no boxes"),
    ],
)
def test_read_boxes_rejects(tmp_path: Path, content: str, problem: str) -> None:
    path = tmp_path / "gt.txt"
    path.write_text(content)
    with pytest.raises(InputError, match=problem):
        read_boxes(path)


def test_read_boxes_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_boxes(tmp_path / "gt.txt")


# -- writing ---------------------------------------------------------------------------------


def test_writer_round_trip(tmp_path: Path, clip: Clip) -> None:
    with open_writer(tmp_path / "out.mp4", 30, (WIDTH, HEIGHT)) as writer:
        for image in clip.frames:
            writer.write(image)
        assert writer.frames_written == FRAMES
    with open_source(str(tmp_path / "out.mp4")) as source:
        assert len(list(source)) == FRAMES


def test_writer_refuses_wrong_frame_size(tmp_path: Path) -> None:
    with open_writer(tmp_path / "out.avi", 30, (WIDTH, HEIGHT)) as writer:
        with pytest.raises(ValueError, match="does not match"):
            writer.write(np.zeros((HEIGHT, WIDTH + 2, 3), np.uint8))


@pytest.mark.parametrize(
    ("name", "problem"),
    [("missing/out.mp4", "does not exist"), ("out.mkv", "unsupported video extension")],
)
def test_writer_errors(tmp_path: Path, name: str, problem: str) -> None:
    with pytest.raises(InputError, match=problem):
        open_writer(tmp_path / name, 30, (WIDTH, HEIGHT))


def test_writer_rejects_bad_fps(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="frame rate"):
        open_writer(tmp_path / "out.mp4", 0, (WIDTH, HEIGHT))


def test_frame_is_index_and_image() -> None:
    frame = Frame(3, np.zeros((2, 2, 3), np.uint8))
    assert frame.index == 3 and frame.image.shape == (2, 2, 3)


def test_video_ending_early_is_reported_once(tmp_path: Path, clip: Clip) -> None:
    path = write_video(clip, tmp_path / "clip.avi")
    _corrupt_mjpeg_frames(path, FRAMES - 3, FRAMES - 2, FRAMES - 1)
    bad = Collector()
    with open_source(str(path), on_bad_frame=bad) as source:
        frames = list(source)
    assert [f.index for f in frames] == list(range(FRAMES - 3))
    # One report for the missing tail, not one per frame.
    assert len(bad.calls) == 1
    assert bad.calls[0][0] == FRAMES - 3 and f"announces {FRAMES} frames" in bad.calls[0][1]
