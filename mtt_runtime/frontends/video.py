"""Frame sources (video file, folder of frames, camera), box parsing and video writing.

Everything here reports the user's mistakes as :class:`~mtt_runtime.errors.InputError` with a
one-line message, so a CLI can print ``mtt: error: <message>`` and exit 2. A frame that fails to
decode in the middle of a source is not an error: it is reported through ``on_bad_frame`` and
skipped, and ``Frame.index`` keeps counting source positions so that ground-truth lines stay
aligned with the frames that were read.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

import cv2
import numpy as np

from mtt_runtime.atomic_output import check_writable
from mtt_runtime.crop import box_problem
from mtt_runtime.errors import InputError, finite_number, plain_float

# FFmpeg writes its own diagnostics (e.g. "moov atom not found" for a text file named .mp4)
# straight to stderr, which breaks the CLI's one-line error contract; our InputError already says
# it in one line. OpenCV reads this variable once, when its FFmpeg backend starts, so it is set at
# import. setdefault: a user who sets it (to debug a codec problem) keeps their value.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

IMAGE_EXTENSIONS: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp")
# An OTB sequence folder's ground truth, beside its img/ folder (or its frames).
OTB_GROUND_TRUTH = "groundtruth_rect.txt"
DEFAULT_FPS = 30.0
VIDEO_FOURCC: dict[str, str] = {".mp4": "mp4v", ".avi": "MJPG"}

# Consecutive failed reads tolerated before a stream counts as finished. A corrupt packet costs
# one failed read and decoding resumes at the next frame; a truncated file fails at every read,
# so a file's bound only limits how long we probe (failed reads at end of file are cheap). A
# camera read can block for seconds before failing, hence the small bound there.
MAX_FILE_READ_FAILURES = 30
MAX_CAMERA_READ_FAILURES = 3

BadFrameCallback = Callable[[int, str], None]


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded frame: its position in the source and an HxWx3 uint8 BGR image."""

    index: int
    image: np.ndarray


def _quiet_opencv() -> AbstractContextManager[None]:
    """Silence OpenCV's own logging (e.g. "[ WARN ] ... can't open camera by index") briefly.

    Used around opening captures and writers only, whose failures we report ourselves.
    """
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:  # a build without cv2.utils.logging: leave the logs alone
        return nullcontext()
    return _silenced(logging)


@contextmanager
def _silenced(logging: Any) -> Iterator[None]:  # cv2.utils.logging, which has no stub type
    previous = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(previous)


def _stream_api() -> int:
    # Asking for FFmpeg explicitly stops OpenCV from trying its other backends on a bad file,
    # which print their own parse errors ("Unexpected element. Expected: LIST") to stderr.
    if cv2.videoio_registry.hasBackend(cv2.CAP_FFMPEG):
        return cv2.CAP_FFMPEG
    return cv2.CAP_ANY


def _to_bgr(image: np.ndarray) -> np.ndarray | None:
    """HxWx3 uint8 BGR from what a decoder returned, or None if it is nothing usable."""
    if image is None or image.size == 0 or image.dtype != np.uint8:
        return None
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return np.ascontiguousarray(image)
    return None


def _read_image(path: Path) -> tuple[np.ndarray | None, str]:
    """Decode one image file to BGR; on failure return (None, reason)."""
    try:
        # imdecode from bytes rather than imread: it handles non-ASCII paths on every OS and
        # lets an unreadable file be told apart from an undecodable one.
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or exc})"
    if data.size == 0:
        return None, "empty file"
    # IMREAD_COLOR turns grayscale and 16-bit images into 8-bit BGR.
    image = _to_bgr(cv2.imdecode(data, cv2.IMREAD_COLOR))
    if image is None:
        return None, "not a decodable image"
    return image, ""


def _natural_key(name: str) -> list[object]:
    # Sorting "2.jpg" before "10.jpg": plain string order breaks frame folders that are not
    # zero-padded, and equals this order for zero-padded names (OTB's 0001.jpg, UAV123's 000001).
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _list_images(folder: Path) -> list[Path]:
    try:
        entries = list(folder.iterdir())
    except OSError as exc:
        raise InputError(f"{folder}: cannot list folder ({exc.strerror or exc})") from None
    images = [
        p
        for p in entries
        # Dot files are skipped: macOS leaves "._0001.jpg" metadata twins next to each frame.
        if p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".") and p.is_file()
    ]
    return sorted(images, key=lambda p: _natural_key(p.name))


def _valid_fps(value: float) -> float:
    # Containers without a rate report 0 (or nonsense like 90000 for a timebase); fall back.
    if math.isfinite(value) and 0.0 < value <= 1000.0:
        return float(value)
    return DEFAULT_FPS


def _default_bad_frame_callback(name: str) -> BadFrameCallback:
    def warn(index: int, reason: str) -> None:
        print(f"mtt: warning: {name}: frame {index} skipped: {reason}", file=sys.stderr)

    return warn


_Closable = TypeVar("_Closable", bound="_ClosedOnExit")


class _ClosedOnExit:
    """``with thing:`` calls ``thing.close()`` on the way out, whatever happened inside."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self: _Closable) -> _Closable:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class FrameSource(_ClosedOnExit):
    """An iterable of :class:`Frame` from a video file, a folder of frames or a camera.

    Attributes: ``name`` (file stem, sequence folder name or ``camera<N>``), ``kind``
    (``"video"``, ``"folder"`` or ``"camera"``), ``fps`` (30.0 when unknown), ``frame_count``
    (source positions, bad frames included; None when unknown, e.g. a camera; a video's count is
    what its header announces), ``positions`` (positions passed so far, skipped ones included:
    after iteration, the frame count as read).

    Iterating a file or folder again starts over at frame 0; a camera just goes on. Use as a
    context manager (or call :meth:`close`) to release the capture.
    """

    kind = "source"

    def __init__(
        self,
        name: str,
        fps: float,
        frame_count: int | None,
        on_bad_frame: BadFrameCallback | None,
        rewindable: bool,
    ) -> None:
        self.name = name
        self.fps = fps
        self.frame_count = frame_count
        self._on_bad_frame = on_bad_frame or _default_bad_frame_callback(name)
        self.positions = 0
        self._rewindable = rewindable
        self._stream: Iterator[Frame] | None = None
        # Frames pulled from the stream (by first_frame) that iteration has not handed out yet.
        self._buffer: list[Frame] = []
        self._first: Frame | None = None
        self._iterated = False
        self._closed = False

    # -- for subclasses -------------------------------------------------------------------------
    def _generate(self) -> Iterator[Frame]:
        raise NotImplementedError

    def _no_frames_message(self) -> str:
        raise NotImplementedError

    def _release(self) -> None:
        """Release resources not owned by a running generator."""

    def _report(self, index: int, reason: str) -> None:
        self._on_bad_frame(index, reason)

    # -- public ---------------------------------------------------------------------------------
    def first_frame(self) -> Frame:
        """The first decodable frame (normally index 0), without taking it from iteration.

        Raises InputError if the source yields no frame at all.
        """
        if self._closed:
            raise ValueError(f"{self.name}: source is closed")
        if self._first is None:
            frame = next(self._current_stream(), None)
            if frame is None:
                raise InputError(self._no_frames_message())
            self._first = frame
            self._buffer.append(frame)
        return self._first

    def __iter__(self) -> Iterator[Frame]:
        if self._closed:
            raise ValueError(f"{self.name}: source is closed")
        if self._iterated and self._rewindable:
            self._restart()
        self._iterated = True
        return self._iterate()

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()  # runs the generator's finally: releases its capture
            self._stream = None
        self._release()
        self._buffer.clear()
        self._closed = True

    def __repr__(self) -> str:
        return (
            f"<{type(self).__name__} {self.name!r} kind={self.kind} fps={self.fps:g} "
            f"frame_count={self.frame_count}>"
        )

    # -- internals ------------------------------------------------------------------------------
    def _current_stream(self) -> Iterator[Frame]:
        if self._stream is None:
            self._stream = self._generate()
        return self._stream

    def _restart(self) -> None:
        if self._stream is not None:
            self._stream.close()
        self._stream = None
        self._buffer.clear()

    def _iterate(self) -> Iterator[Frame]:
        while self._buffer:
            yield self._buffer.pop(0)
        # A for loop, not "yield from": abandoning this iterator (a break in the caller) must
        # not close the underlying stream, or a camera could not be iterated on afterwards.
        for frame in self._current_stream():  # noqa: UP028 - see above
            yield frame

    def _read_loop(
        self,
        capture: cv2.VideoCapture,
        expect_more: Callable[[int], bool],
        max_failures: int,
        ended_early: Callable[[int], str],
    ) -> Iterator[Frame]:
        """Frames from a cv2 capture; failed reads where more frames are expected are skipped.

        Failed positions are reported only once a later read succeeds; if none does, the
        stream ended early and that is reported once (not per missing frame). Nothing is
        reported if no frame was read at all: first_frame's InputError says it instead.
        """
        index = 0
        failed: list[int] = []
        yielded = False
        while True:
            ok, raw = capture.read()
            image = _to_bgr(raw) if ok else None
            if image is not None:
                self.positions = index + 1
                for bad in failed:
                    self._report(bad, "could not be decoded")
                failed.clear()
                yielded = True
                yield Frame(index, image)
                index += 1
                continue
            if not expect_more(index) or len(failed) >= max_failures:
                break
            failed.append(index)
            index += 1
            # Failed reads are positions too: a truncated file's last frames are skipped frames.
            self.positions = index
        if failed and yielded:
            self._report(failed[0], ended_early(failed[0]))


class _VideoFileSource(FrameSource):
    kind = "video"

    def __init__(self, path: Path, on_bad_frame: BadFrameCallback | None) -> None:
        capture = self._open(path)
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        super().__init__(
            name=path.stem,
            fps=_valid_fps(capture.get(cv2.CAP_PROP_FPS)),
            # <= 0 means the container does not say; reading decides then.
            frame_count=count if count > 0 else None,
            on_bad_frame=on_bad_frame,
            rewindable=True,
        )
        self.path = path
        # The capture opened for validation serves the first stream; a restart reopens.
        self._capture: cv2.VideoCapture | None = capture

    @staticmethod
    def _open(path: Path) -> cv2.VideoCapture:
        if not os.access(path, os.R_OK):
            raise InputError(f"{path}: permission denied")
        if path.stat().st_size == 0:
            raise InputError(f"{path}: file is empty, not a video")
        with _quiet_opencv():
            capture = cv2.VideoCapture(str(path), _stream_api())
        if not capture.isOpened():
            capture.release()
            raise InputError(
                f"{path}: not a video OpenCV can read (unknown format, unsupported codec "
                "or damaged file)"
            )
        return capture

    def _generate(self) -> Iterator[Frame]:
        capture = self._capture if self._capture is not None else self._open(self.path)
        self._capture = None
        count = self.frame_count
        try:
            yield from self._read_loop(
                capture,
                expect_more=lambda index: count is not None and index < count,
                max_failures=MAX_FILE_READ_FAILURES,
                ended_early=lambda index: (
                    f"no frame could be read from frame {index} on, although the video "
                    f"header announces {count} frames (truncated file?)"
                ),
            )
        finally:
            capture.release()

    def _release(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _no_frames_message(self) -> str:
        if self.frame_count:
            return (
                f"{self.path}: none of the {self.frame_count} frames the video header "
                "announces could be decoded"
            )
        return f"{self.path}: video contains no frames"


class _FolderSource(FrameSource):
    kind = "folder"

    def __init__(
        self, folder: Path, images: list[Path], name: str, on_bad_frame: BadFrameCallback | None
    ) -> None:
        super().__init__(
            name=name,
            fps=DEFAULT_FPS,
            frame_count=len(images),
            on_bad_frame=on_bad_frame,
            rewindable=True,
        )
        self.path = folder
        self.image_paths = images

    def _generate(self) -> Iterator[Frame]:
        shape: tuple[int, ...] | None = None
        for index, path in enumerate(self.image_paths):
            self.positions = index + 1
            image, reason = _read_image(path)
            if image is None:
                self._report(index, f"{path.name}: {reason}")
                continue
            if shape is None:
                shape = image.shape
            elif image.shape != shape:
                # A tracker's state is in pixel coordinates of one frame size; a stray image of
                # another size is treated like a corrupt frame rather than resized silently.
                self._report(
                    index,
                    f"{path.name}: size {image.shape[1]}x{image.shape[0]} differs from the "
                    f"first frame's {shape[1]}x{shape[0]}",
                )
                continue
            yield Frame(index, image)

    def _no_frames_message(self) -> str:
        return f"{self.path}: none of the {len(self.image_paths)} images could be decoded"


class _CameraSource(FrameSource):
    kind = "camera"

    def __init__(self, device: int, on_bad_frame: BadFrameCallback | None) -> None:
        with _quiet_opencv():
            capture = cv2.VideoCapture(device)
        if not capture.isOpened():
            capture.release()
            raise InputError(f"camera {device}: could not be opened (no such device, or busy)")
        super().__init__(
            name=f"camera{device}",
            fps=_valid_fps(capture.get(cv2.CAP_PROP_FPS)),
            frame_count=None,
            on_bad_frame=on_bad_frame,
            rewindable=False,  # a live feed cannot be replayed; iterating again continues it
        )
        self.device = device
        self._capture: cv2.VideoCapture | None = capture

    def _generate(self) -> Iterator[Frame]:
        capture = self._capture
        if capture is None:
            return
        try:
            yield from self._read_loop(
                capture,
                expect_more=lambda index: True,
                max_failures=MAX_CAMERA_READ_FAILURES,
                ended_early=lambda index: f"camera stopped delivering frames at frame {index}",
            )
        finally:
            capture.release()
            self._capture = None

    def _release(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _no_frames_message(self) -> str:
        return f"camera {self.device}: opened but delivered no frame"


def open_source(
    spec: str | os.PathLike[str], on_bad_frame: BadFrameCallback | None = None
) -> FrameSource:
    """Open a video file, a folder of frames, an OTB sequence folder or a camera.

    ``spec``: a string of ASCII digits is a camera index ("0"; write "./0" for a file named 0);
    a folder is read as image frames (jpg/jpeg/png/bmp, natural name order), or, if it holds
    none, its ``img/`` subfolder (OTB layout); anything else is opened as a video file.
    ``on_bad_frame(index, reason)`` is called for each frame that is skipped mid-stream
    (default: a one-line warning on stderr).

    The first frame is decoded here, so a source that yields nothing fails now, with an
    InputError, and ``first_frame()`` is free afterwards.
    """
    text = os.fspath(spec)
    if not text.strip():
        raise InputError(
            "no video source given (expected a video file, a folder of frames or a camera index)"
        )
    source: FrameSource
    if re.fullmatch(r"[0-9]+", text):
        source = _CameraSource(int(text), on_bad_frame)
    else:
        path = Path(text).expanduser()
        if not path.exists():
            raise InputError(f"{text}: no such file or folder")
        if path.is_dir():
            source = _open_folder(path, on_bad_frame)
        else:
            source = _VideoFileSource(path, on_bad_frame)
    try:
        source.first_frame()
    except BaseException:
        source.close()
        raise
    return source


def source_files(spec: str | os.PathLike[str]) -> list[Path]:
    """The files a source reads and the ground truth that comes with it: a folder's frames and
    OTB ground truth (beside them, or beside their img/ folder), a video's ``.gt.txt``. None of
    them may be an output. Empty for a camera or a path that does not exist."""
    text = os.fspath(spec)
    path = Path(text).expanduser()
    if re.fullmatch(r"[0-9]+", text) or not path.exists():
        return []
    if not path.is_dir():
        return [path, path.with_name(path.name + ".gt.txt")]
    try:
        images = _list_images(path)
        if not images and (path / "img").is_dir():
            images = _list_images(path / "img")
    except InputError:  # unreadable: open_source says so
        images = []
    beside = [path / OTB_GROUND_TRUTH]
    if path.name == "img":  # an OTB sequence's frame folder: its ground truth is one up
        beside.append(path.parent / OTB_GROUND_TRUTH)
    return [*images, *beside]


def _open_folder(folder: Path, on_bad_frame: BadFrameCallback | None) -> _FolderSource:
    if not os.access(folder, os.R_OK | os.X_OK):
        raise InputError(f"{folder}: permission denied")
    images = _list_images(folder)
    name = folder.resolve().name or str(folder)
    if not images and (folder / "img").is_dir():
        images = _list_images(folder / "img")
        if images:
            # OTB layout: the sequence folder names the sequence; frames are in img/.
            return _FolderSource(folder / "img", images, name, on_bad_frame)
    if not images:
        raise InputError(
            f"{folder}: folder contains no images ({', '.join(IMAGE_EXTENSIONS)}) "
            "and no img/ subfolder with images"
        )
    return _FolderSource(folder, images, name, on_bad_frame)


# -- boxes -----------------------------------------------------------------------------------

# Comma with optional spaces, or a run of whitespace (OTB files use commas or tabs).
_FIELD_SEPARATOR = re.compile(r"\s*,\s*|\s+")


def _split_fields(text: str) -> list[str]:
    stripped = text.strip()
    return _FIELD_SEPARATOR.split(stripped) if stripped else []


def parse_box(text: str) -> tuple[float, float, float, float]:
    """Parse "x,y,w,h" (0-based pixels; commas, spaces or tabs between the numbers).

    Raises InputError on a wrong count, non-numbers, NaN/inf, or non-positive w or h.
    """
    shown = text.strip()
    fields = _split_fields(text)
    if len(fields) != 4:
        raise InputError(
            f"invalid box {shown!r}: expected 4 numbers x,y,w,h, got {len(fields)}"
        )
    values: list[float] = []
    for label, field in zip("xywh", fields, strict=True):
        if not field:
            raise InputError(f"invalid box {shown!r}: {label} is empty")
        values.append(finite_number(field, f"invalid box {shown!r}: {label}"))
    x, y, w, h = values
    if w <= 0 or h <= 0:
        raise InputError(f"invalid box {shown!r}: width and height must be positive")
    return x, y, w, h


def check_box_in_frame(
    box: tuple[float, float, float, float] | np.ndarray, frame_shape: tuple[int, ...]
) -> None:
    """Raise InputError unless ``box`` (x,y,w,h) can start a track in a frame of shape
    (H, W[, C]): the tracker's own rule (:func:`mtt_runtime.crop.box_problem`), in one line.

    A box partly outside the frame is accepted: targets entering the view are legitimate.
    """
    problem = box_problem(box, frame_shape)
    if problem:
        raise InputError(problem)


def read_boxes(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a ground-truth file: one x,y,w,h box per line -> float64 array (F, 4).

    Fields may be separated by commas, tabs or spaces. Lines of NaN (frames where the target is
    absent, as in UAV123) are kept as NaN so that row i stays frame i; for the same reason an
    empty line inside the file is an error, while trailing empty lines are ignored.
    """
    file = Path(path)
    try:
        # utf-8-sig: files saved by Windows tools may start with a byte-order mark.
        text = file.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{file}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or "not a text file"
        raise InputError(f"{file}: cannot read boxes ({reason})") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    rows: list[list[float]] = []
    for number, line in enumerate(lines, start=1):
        fields = _split_fields(line)
        if len(fields) != 4:
            what = "empty line" if not fields else f"{len(fields)} fields"
            raise InputError(f"{file}:{number}: expected x,y,w,h, got {what}")
        try:
            values = [plain_float(field) for field in fields]
        except ValueError:
            raise InputError(f"{file}:{number}: not a number in {line.strip()!r}") from None
        if any(math.isinf(v) for v in values):
            raise InputError(f"{file}:{number}: infinite value in {line.strip()!r}")
        rows.append(values)
    if not rows:
        raise InputError(f"{file}: contains no boxes")
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


# -- writing ---------------------------------------------------------------------------------


class VideoWriter(_ClosedOnExit):
    """A cv2.VideoWriter that refuses frames it would silently drop (wrong size or type)."""

    def __init__(
        self, path: Path, writer: cv2.VideoWriter, fps: float, frame_size: tuple[int, int]
    ) -> None:
        self.path = path
        self.fps = fps
        self.frame_size = frame_size
        self.frames_written = 0
        self._writer: cv2.VideoWriter | None = writer

    def write(self, image: np.ndarray) -> None:
        """Append one HxWx3 uint8 BGR frame (grayscale is converted) of size ``frame_size``."""
        if self._writer is None:
            raise ValueError(f"{self.path}: writer is closed")
        width, height = self.frame_size
        bgr = _to_bgr(np.asarray(image))
        if bgr is None or bgr.shape[:2] != (height, width):
            shape = getattr(image, "shape", None)
            dtype = getattr(image, "dtype", None)
            # cv2.VideoWriter drops such frames without a word; fail loudly instead.
            raise ValueError(
                f"{self.path}: frame of shape {shape} and dtype {dtype} does not match the "
                f"writer's {width}x{height} uint8 BGR"
            )
        self._writer.write(bgr)
        self.frames_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


def count_video_frames(path: str | os.PathLike[str]) -> int:
    """How many frames of the video at ``path`` decode (0 when it does not open)."""
    with _quiet_opencv():
        capture = cv2.VideoCapture(str(path))
    count = 0
    try:
        while capture.grab():
            count += 1
    finally:
        capture.release()
    return count


def open_writer(
    path: str | os.PathLike[str], fps: float, frame_size: tuple[int, int]
) -> VideoWriter:
    """Open a video for writing: 'mp4v' for .mp4, 'MJPG' for .avi.

    ``frame_size`` is (width, height), as cv2 has it. Raises InputError if the file cannot be
    written (unsupported extension, missing or read-only folder, codec unavailable) or fps is not
    positive. Note: FFmpeg's encoders round odd sizes down to even.
    """
    file = Path(path).expanduser()
    suffix = file.suffix.lower()
    if suffix not in VIDEO_FOURCC:
        raise InputError(
            f"{file}: unsupported video extension {suffix or '(none)'!r}; use "
            + " or ".join(VIDEO_FOURCC)
        )
    file = check_writable(file)
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"{file}: frame rate must be a positive number, got {fps!r}")
    width, height = (int(v) for v in frame_size)
    if width <= 0 or height <= 0:
        raise InputError(f"{file}: frame size must be positive, got {width}x{height}")
    fourcc = cv2.VideoWriter_fourcc(*VIDEO_FOURCC[suffix])
    with _quiet_opencv():
        writer = cv2.VideoWriter(str(file), _stream_api(), fourcc, rate, (width, height))
    if not writer.isOpened():
        writer.release()
        raise InputError(
            f"{file}: could not open a {VIDEO_FOURCC[suffix]} video writer (codec unavailable?)"
        )
    return VideoWriter(file, writer, rate, (width, height))
