"""``mtt-run``: track one target through a video, a folder of frames or a camera.

The command checks everything the user controls (options, output paths, ground truth, video,
init box, model) before it tracks the first frame, so a mistake costs no tracking time and
leaves no file behind. Outputs go to temporary names next to their targets and are renamed when
the run ends, also on Ctrl-C, so a file under the name the user asked for is always complete.
"""

from __future__ import annotations

import json
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import click
import cv2
import numpy as np

from mtt_runtime.atomic_output import OutputError, StagedFile, check_writable, commit_all
from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.engines.factory import engine_notes, precision_choice, preflight
from mtt_runtime.engines.precision import AUTO, PRECISION_CHOICES, check_precision
from mtt_runtime.engines.threads import check_threads
from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.scoring import PRECISION_PX, score_sequence
from mtt_runtime.frontends.cli_support import NUMBER, MttCommand, parse_box_option, user_errors
from mtt_runtime.frontends.video import (
    IMAGE_EXTENSIONS,
    VIDEO_FOURCC,
    FrameSource,
    VideoWriter,
    check_box_in_frame,
    count_video_frames,
    open_source,
    open_writer,
    read_boxes,
    source_files,
)
from mtt_runtime.tracker import STAGES, Box, Tracker

PROG = "mtt-run"
# Without a terminal (logs, CI) the progress is one line this often, not a redrawn bar.
LOG_EVERY_S = 10.0

_INIT_COLOUR = (0, 255, 255)  # BGR yellow: the user's box
_TRACK_COLOUR = (0, 255, 0)  # BGR green: the tracker's box
_LOST_COLOUR = (0, 0, 255)  # red: the box of a lost target, where its search follows it


@dataclass
class _Entry:
    """One source frame of the run, as --output and --json report it."""

    frame: int
    box: Box
    confidence: float | None  # None: the init frame, or a skipped frame
    memory_updated: bool = False
    latency_s: float | None = None  # None: a skipped frame
    skipped: bool = False
    timings: dict[str, float] = field(default_factory=dict)
    # Whether the tracker says the target is in view (the model's presence rule; always
    # without it), and the score that says it.
    present: bool = True
    presence: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "frame": self.frame,
            "box": [_json_number(v) for v in self.box],
            "confidence": _json_number(self.confidence),
            "present": self.present,
            "presence": _json_number(self.presence),
            "memory_updated": self.memory_updated,
            "latency_ms": _json_number(None if self.latency_s is None else 1e3 * self.latency_s),
            "skipped": self.skipped,
        }


def _json_number(value: float | None) -> float | None:
    # JSON has no NaN or inf; null says "no value" without making the file unreadable.
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), 6)


def _json_text(document: dict[str, Any]) -> str:
    """Indented JSON, except that each per-frame entry stays on one line (readable, greppable)."""
    head = {k: v for k, v in document.items() if k != "frames"}
    frames = ",\n".join("  " + json.dumps(f) for f in document.get("frames", []))
    text = json.dumps(head, indent=1)
    return text[: text.rfind("}")].rstrip() + f',\n "frames": [\n{frames}\n ]\n}}\n'


def format_box(box: Box) -> str:
    """``x,y,w,h`` with up to 3 decimals and no trailing zeros ("300,160,48,32")."""

    def number(v: float) -> str:
        text = f"{v:.3f}".rstrip("0").rstrip(".")
        return "0" if text == "-0" else text

    return ",".join(number(float(v)) for v in box)


# -- output paths ------------------------------------------------------------------------------


def _check_outputs(outputs: dict[str, Path | None], inputs: dict[str, Path | None],
                   video: str) -> None:
    """Every output writable, and none of them an input: VIDEO, --gt, a frame of a folder, or
    the ground truth that comes with VIDEO (an output replaces its file when the run ends)."""
    seen: dict[Path, str] = {}
    for path in source_files(video):
        if path.is_file():
            is_frame = path.suffix.lower() in IMAGE_EXTENSIONS and Path(video).is_dir()
            seen[path.resolve()] = "a frame of VIDEO" if is_frame else "VIDEO's ground truth"
    for option, path in inputs.items():
        if path is not None and path.exists():
            seen[path.resolve()] = option
    for option, path in outputs.items():
        if path is None:
            continue
        check_writable(path, option)
        if option == "--save-video" and path.suffix.lower() not in VIDEO_FOURCC:
            raise InputError(
                f"--save-video {path}: unsupported extension {path.suffix or '(none)'!r}; "
                f"use {' or '.join(VIDEO_FOURCC)}"
            )
        key = path.resolve()
        if key in seen:
            raise InputError(f"{option} and {seen[key]} name the same file ({path})")
        seen[key] = option


class _TextOutput:
    """A text file staged under a unique temporary name until the run's outputs commit."""

    def __init__(self, option: str, path: Path) -> None:
        self.option, self.path = option, path
        self.staged: StagedFile | None = None
        self._file: IO[str] | None = None

    def open(self) -> None:
        self.staged = StagedFile(self.path, self.option)
        self._file = self.staged.open("w")

    def write(self, text: str) -> None:
        assert self._file is not None and self.staged is not None
        try:
            self._file.write(text)
            # Flushed per write: what was tracked survives a hard kill, under the temporary name.
            self._file.flush()
        except OSError as exc:
            raise self.staged.error(exc) from None

    def close(self) -> StagedFile:
        if self._file is None:
            self.open()
        assert self._file is not None and self.staged is not None
        try:
            self._file.close()
        except OSError as exc:
            raise self.staged.error(exc) from None
        self._file = None
        return self.staged

    def discard(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.staged is not None:
            self.staged.discard()


class _Outputs:
    """Every output of a run: opened before the first frame; at the end all of them are
    complete on disk before any replaces its target, or none does."""

    def __init__(self, output: Path | None, json_path: Path | None, video: Path | None,
                 absent_rows: str = "last") -> None:
        self.boxes = _TextOutput("--output", output) if output else None
        # What an --output line holds while the target is lost: the tracker's box (readable by
        # every OTB tool) or NaN (the target's absence, as OTB ground truth marks it).
        self.absent_rows = absent_rows
        self.json = _TextOutput("--json", json_path) if json_path else None
        self.video_path = video
        self.video_file: StagedFile | None = None
        self.video: VideoWriter | None = None

    def open(self, fps: float, frame_size: tuple[int, int]) -> None:
        if self.boxes:
            self.boxes.open()
        if self.video_path:
            self.video_file = StagedFile(self.video_path, "--save-video", keep_suffix=True)
            self.video = open_writer(self.video_file.tmp, fps, frame_size)

    def add(self, entry: _Entry, image: np.ndarray | None) -> None:
        if self.boxes:
            absent = not entry.present and self.absent_rows == "nan"
            self.boxes.write(("nan,nan,nan,nan" if absent else format_box(entry.box)) + "\n")
        if self.video is not None and image is not None:
            self.video.write(_draw(image, entry))

    def commit(self, document: dict[str, Any]) -> list[tuple[str, Path]]:
        staged: list[StagedFile] = []
        written: list[tuple[str, Path]] = []
        if self.boxes:
            staged.append(self.boxes.close())
            written.append(("boxes", self.boxes.path))
        if self.json:
            self.json.open()
            self.json.write(_json_text(document))
            staged.append(self.json.close())
            written.append(("json", self.json.path))
        if self.video is not None and self.video_file is not None:
            self.video.close()
            self._check_video(self.video, self.video_file)
            staged.append(self.video_file)
            written.append(("video", self.video_file.path))
        commit_all(staged)
        return written

    @staticmethod
    def _check_video(video: VideoWriter, staged: StagedFile) -> None:
        # OpenCV's writer drops frames it cannot write (a full disk) without a word: only
        # reading the file back tells a whole video from a truncated one.
        readable = count_video_frames(staged.tmp)
        if readable != video.frames_written:
            raise OutputError(
                f"--save-video {staged.path}: wrote {video.frames_written} frames but "
                f"{readable} read back (full disk?); nothing written"
            )

    def discard(self) -> None:
        for out in (self.boxes, self.json):
            if out:
                out.discard()
        if self.video is not None:
            self.video.close()
        if self.video_file is not None:
            self.video_file.discard()


def _draw(image: np.ndarray, entry: _Entry) -> np.ndarray:
    out = image.copy()
    x, y, w, h = entry.box
    init = entry.confidence is None  # skipped entries, the other kind without one, have no image
    colour = _INIT_COLOUR if init else _TRACK_COLOUR
    # Pixel i spans [i, i+1), so the last pixel inside the box is x + w - 1.
    cv2.rectangle(out, (round(x), round(y)), (round(x + w) - 1, round(y + h) - 1), colour, 2)
    label = f"#{entry.frame} " + ("init" if init else f"conf {entry.confidence:.2f}")
    if not entry.present:
        colour = _LOST_COLOUR
        label += " lost: searching"
    if entry.memory_updated:
        label += " mem"
    cv2.putText(out, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return out


# -- progress ----------------------------------------------------------------------------------


@contextmanager
def _ctrl_c_deferred() -> Iterator[None]:
    """Hold a Ctrl-C that arrives inside the block until it ends (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[object] = []
    previous = signal.signal(signal.SIGINT, lambda *args: caught.append(args))
    try:
        yield
    finally:
        # None: a handler not set from Python; restore Python's own then.
        signal.signal(signal.SIGINT, signal.default_int_handler if previous is None else previous)
    if caught and previous is not signal.SIG_IGN:
        raise KeyboardInterrupt


@contextmanager
def _progress(quiet: bool, total: int | None, label: str) -> Iterator[Callable[[int], None]]:
    """Yields ``tick(frames_done)``: a bar on a terminal, else a "frame k/N" line now and then."""
    if quiet:
        yield lambda done: None
        return
    shown_total = "?" if total is None else str(total)
    if not sys.stderr.isatty():
        last = [time.monotonic()]

        def log(done: int) -> None:
            now = time.monotonic()
            if now - last[0] >= LOG_EVERY_S:
                last[0] = now
                click.echo(f"{PROG}: frame {done}/{shown_total}", err=True)

        yield log
        return
    if total is None:  # a camera, or a container that does not say: a counter
        def count(done: int) -> None:
            click.echo(f"\r{label}: frame {done}", err=True, nl=False)

        try:
            yield count
        finally:
            click.echo("", err=True)
        return
    with click.progressbar(length=total, label=label, file=sys.stderr, show_pos=True) as bar:
        state = [0]

        def advance(done: int) -> None:
            bar.update(done - state[0])
            state[0] = done

        yield advance


# -- the run -----------------------------------------------------------------------------------


@dataclass
class _Run:
    entries: list[_Entry] = field(default_factory=list)
    skipped: int = 0
    interrupted: bool = False


def _track(
    source: FrameSource,
    tracker: Tracker,
    init_box: Box,
    outputs: _Outputs,
    limit: int | None,
    tick: Callable[[int], None],
) -> _Run:
    """Init on the first frame, then update on every later one; Ctrl-C ends it early."""
    run = _Run()
    first = source.first_frame()

    def record(entry: _Entry, image: np.ndarray | None) -> bool:
        """Append one entry; False once the --frames limit is reached."""
        with _ctrl_c_deferred():  # a frame is in every output or in none
            run.entries.append(entry)
            outputs.add(entry, image)
        return limit is None or len(run.entries) < limit

    def fill_gap(up_to: int) -> bool:
        # Undecodable frames repeat the last box, so line i of --output stays frame i.
        while len(run.entries) < up_to:
            run.skipped += 1
            last = run.entries[-1] if run.entries else None
            box = last.box if last is not None else init_box
            present = last.present if last is not None else True
            if not record(_Entry(len(run.entries), box, None, skipped=True, present=present),
                          None):
                return False
        return True

    try:
        if not fill_gap(first.index):
            return run
        start = time.perf_counter()
        tracker.init(first.image, init_box)
        more = record(_Entry(first.index, init_box, None, latency_s=time.perf_counter() - start),
                      first.image)
        tick(len(run.entries))
        if not more:
            return run
        for frame in source:
            if frame.index <= first.index:  # iteration starts over with the first frame
                continue
            if not fill_gap(frame.index):
                return run
            start = time.perf_counter()
            result = tracker.update(frame.image)
            latency = time.perf_counter() - start
            entry = _Entry(frame.index, result.box, result.confidence, result.memory_updated,
                           latency, timings=result.timings, present=result.present,
                           presence=result.presence)
            more = record(entry, frame.image)
            tick(len(run.entries))
            if not more:
                return run
        # Frames that failed after the last good one (a corrupt last image, a truncated file).
        fill_gap(source.positions)
    except KeyboardInterrupt:
        run.interrupted = True
    return run


def _stats(run: _Run) -> dict[str, Any]:
    updates = [e for e in run.entries if e.timings]
    update_s = sum(e.latency_s or 0.0 for e in updates)
    latency = {
        stage: 1e3 * float(np.mean([e.timings.get(stage, 0.0) for e in updates]))
        for stage in STAGES
    } if updates else {}
    if updates:
        latency["total"] = 1e3 * update_s / len(updates)
    return {
        "frames": len(run.entries),
        "skipped": run.skipped,
        "absent": sum(not e.present for e in run.entries),
        "updates": len(updates),
        "update_seconds": update_s,
        "fps": len(updates) / update_s if update_s > 0 else None,
        "mean_latency_ms": latency,
        "interrupted": run.interrupted,
    }


def _json_summary(stats: dict[str, Any]) -> dict[str, Any]:
    summary = {k: v for k, v in stats.items() if k != "update_seconds"}
    summary["fps"] = _json_number(stats["fps"])
    summary["mean_latency_ms"] = {k: _json_number(v) for k, v in stats["mean_latency_ms"].items()}
    return summary


def _scores(run: _Run, gt: np.ndarray) -> dict[str, Any]:
    """Scores of the frames both the run and the ground truth cover; "note" says what differs."""
    n = min(len(run.entries), len(gt))
    pred = np.array([e.box for e in run.entries[:n]], dtype=np.float64).reshape(-1, 4)
    scores: dict[str, Any] = dict(score_sequence(pred, gt[:n]))
    note = ""
    if len(gt) != len(run.entries):
        note = (
            f"ground truth has {len(gt)} boxes for {len(run.entries)} frames: "
            f"scored the first {n}"
        )
    excluded = n - scores["frames"]
    if excluded:
        extra = f"{excluded} frames without ground truth (NaN or empty box) left out"
        note = f"{note}; {extra}" if note else extra
    scores["note"] = note or None
    return scores


def _fmt_score(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.3f}"


def _print_summary(
    source: FrameSource, model_dir: Path, stats: dict[str, Any],
    scores: dict[str, Any] | None, written: list[tuple[str, Path]],
) -> None:
    height, width = source.first_frame().image.shape[:2]
    click.echo(f"source: {source.name} ({source.kind}, {width}x{height}); model: {model_dir}")
    frames = f"frames: {stats['frames']}"
    if stats["skipped"]:
        frames += f" ({stats['skipped']} undecodable, skipped)"
    if stats["interrupted"]:
        frames += " (interrupted)"
    click.echo(frames)
    if stats["absent"]:
        click.echo(f"target lost on {stats['absent']} of {stats['frames']} frames (flagged "
                   "absent; --json says which)")
    if stats["fps"] is None:
        click.echo("speed: n/a (no frame after the init frame)")
    else:
        click.echo(
            f"speed: {stats['fps']:.2f} FPS ({stats['updates']} "
            f"frame{'s' if stats['updates'] != 1 else ''} after init in "
            f"{stats['update_seconds']:.2f} s of updates)"
        )
        parts = [f"{stage} {ms:.2f}" for stage, ms in stats["mean_latency_ms"].items()]
        click.echo("mean latency per frame (ms): " + ", ".join(parts))
    if scores is not None:
        line = (
            f"precision@{PRECISION_PX:g}px: {_fmt_score(scores['precision'])}, "
            f"success AUC: {_fmt_score(scores['success_auc'])} "
            f"({scores['frames']} frames scored)"
        )
        if scores["note"]:
            line += f" [{scores['note']}]"
        click.echo(line)
    for what, path in written:
        click.echo(f"wrote {what}: {path}")


def _check_numbers(tau: float | None, threads: int, max_frames: int | None) -> None:
    if tau is not None and not math.isfinite(tau):
        raise InputError(f"--tau must be a finite number, got {tau}")
    check_threads(threads, "--threads")
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--frames must be at least 1, got {max_frames}")


def _read_gt(gt: Path | None) -> np.ndarray | None:
    if gt is None:
        return None
    try:
        return read_boxes(gt)
    except InputError as exc:
        raise InputError(f"--gt: {exc}") from None


def _track_and_write(
    source: FrameSource, tracker: Tracker, init_box: Box, outputs: _Outputs,
    max_frames: int | None, quiet: bool, gt_boxes: np.ndarray | None, about: dict[str, Any],
) -> tuple[_Run, dict[str, Any], dict[str, Any] | None, list[tuple[str, Path]]]:
    """Track into the temporary outputs, then write the JSON and commit them all."""
    height, width = source.first_frame().image.shape[:2]
    total = source.frame_count
    if max_frames is not None:
        total = max_frames if total is None else min(total, max_frames)
    outputs.open(source.fps, (width, height))
    with _progress(quiet, total, source.name) as tick:
        run = _track(source, tracker, init_box, outputs, max_frames, tick)
    if not run.entries:
        outputs.discard()
        click.echo(f"{PROG}: interrupted before the first frame; nothing written", err=True)
        sys.exit(130)
    stats = _stats(run)
    scores = None if gt_boxes is None else _scores(run, gt_boxes)
    document = {
        **about,
        "tau": tracker.constants.tau,
        "init": list(init_box),
        "summary": _json_summary(stats),
        "scores": None if scores is None else {
            k: _json_number(v) if isinstance(v, float) else v for k, v in scores.items()
        },
        "frames": [e.to_json() for e in run.entries],
    }
    return run, stats, scores, outputs.commit(document)


def _on_bad_frame(index: int, reason: str) -> None:
    click.echo(f"{PROG}: warning: frame {index} skipped: {reason}", err=True)


@click.command(PROG, cls=MttCommand)
@click.argument("video")
@click.option("--init", "init_text", required=True, metavar="X,Y,W,H",
              help="Target box in the first frame, 0-based pixels (OTB/pysot convention).")
@click.option("--model", "model", type=click.Path(path_type=Path), default=None, metavar="DIR",
              help="Exported model folder [default: $MTT_MODEL, else the 'make demo' model].")
@click.option("--output", "-o", type=click.Path(path_type=Path), default=None, metavar="FILE",
              help="Write one x,y,w,h line per frame (the first is the --init box).")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None, metavar="FILE",
              help="Write per-frame box, confidence, memory update and latency as JSON.")
@click.option("--save-video", type=click.Path(path_type=Path), default=None, metavar="FILE",
              help="Write the frames with the box drawn (.mp4 or .avi).")
@click.option("--gt", type=click.Path(path_type=Path), default=None, metavar="FILE",
              help="Ground-truth boxes (one x,y,w,h per frame): print precision and AUC.")
@click.option("--tau", type=NUMBER, default=None,
              help="Memory-update threshold [default: the model manifest's].")
@click.option("--threads", type=int, default=0, show_default=True,
              help="Engine threads, at most the usable cores (0: the engine chooses).")
@click.option("--precision", default=AUTO, show_default=True,
              help=f"Network precision: {' | '.join(PRECISION_CHOICES)} (auto: the fastest "
                   "variant this CPU runs natively and the model holds, measured once and "
                   "cached; bf16 needs OpenVINO; int8 the model's int8 graphs, which mtt-export "
                   "writes).")
@click.option("--frames", "max_frames", type=int, default=None, metavar="N",
              help="Stop after N frames (the init frame counts).")
@click.option("--absent", "absent_rows", type=click.Choice(["last", "nan"]), default="last",
              show_default=True,
              help="What an --output line holds while the target is lost (a model exported "
                   "with --constant presence=1): the tracker's box (where its search "
                   "follows it from where it was lost), or nan,nan,nan,nan.")
@click.option("--quiet", "-q", is_flag=True, help="No progress on stderr.")
@user_errors(PROG)
def run_main(
    video: str, init_text: str, model: Path | None, output: Path | None,
    json_path: Path | None, save_video: Path | None, gt: Path | None, tau: float | None,
    threads: int, precision: str, max_frames: int | None, absent_rows: str, quiet: bool,
) -> None:
    """Track one target through VIDEO, starting from the --init box in its first frame.

    VIDEO is a video file, a folder of frames (sorted by name; an OTB sequence folder with
    img/ works too) or a camera index (0, 1, ...; write ./0 for a file named 0).

    \b
    A frame that cannot be decoded (or differs in size from the first) is
    reported on stderr and skipped: the tracker does not see it, its --output
    line repeats the previous box (so line i is always frame i, also for the
    frames missing at the end of a truncated file) and its --json entry says
    "skipped": true; --save-video leaves it out.

    \b
    --json FILE holds one object with keys video, model, precision (the variant run),
    precision_choice (it, its backend, why, and the CPU flags), tau, init, summary,
    scores and frames; frames has one entry per --output line:
      {"frame": i, "box": [x, y, w, h], "confidence": c, "present": bool,
       "presence": p, "memory_updated": bool, "latency_ms": t, "skipped": bool}
    confidence is null on the init frame and on skipped frames; latency_ms is
    the tracker's time for the frame (on the init frame: template embedding).
    present is false while the model's presence rule says the target is lost
    (--constant presence=1 at export, as the demo-lt preset has); the box then
    follows the network's answer about where it was lost, and presence is the
    score the rule decides on (1: the target's usual confidence).

    --gt scores the run with the OTB protocol: precision at 20 px (centre
    error) and success AUC (IoU); frames whose ground truth is NaN or empty are
    left out of both.

    Outputs are written under hidden temporary names beside them and renamed onto
    them only when all are complete (--save-video once it reads back whole), so a failed
    run leaves earlier files as they were; a symlink is written through, a device or
    FIFO is refused, and no output may name VIDEO, --gt, a frame of the folder or its
    ground truth. Ctrl-C stops the run
    but keeps the frames tracked so far: outputs and summary are written, and the exit
    code is 130. SIGTERM stops it and writes nothing (earlier files stay as they were, the
    temporary ones are removed; those of a killed run go the next time): exit code 143.
    Errors exit with code 2.

    \b
    Example:
      mtt-run clip.mp4 --init 300,160,48,32 --model model/ -o boxes.txt
      mtt-run Car1/ --init 70,51,107,87 --gt Car1/groundtruth_rect.txt --json car1.json
      mtt-run 0 --init 280,200,80,60 --save-video cam.mp4    # camera 0, Ctrl-C to stop
    """
    # Cheap checks first, nothing opened yet; then the video and its first frame; then the
    # model (the slowest check); then track into temporary outputs.
    init_box = parse_box_option(init_text)
    _check_numbers(tau, threads, max_frames)
    check_precision(precision, "--precision")
    # The same rule as open_source: ASCII digits name a camera, not a file.
    video_path = None if re.fullmatch(r"[0-9]+", video) else Path(video).expanduser()
    _check_outputs(
        {"--output": output, "--json": json_path, "--save-video": save_video},
        {"VIDEO": video_path, "--gt": gt}, video,
    )
    model_dir = resolve_model_dir(model)
    preflight(model_dir, precision, threads)
    gt_boxes = _read_gt(gt)
    with open_source(video, on_bad_frame=_on_bad_frame) as source:
        first = source.first_frame()
        try:
            check_box_in_frame(init_box, first.image.shape)
        except InputError as exc:
            raise InputError(f"--init: {exc}") from None
        tracker = Tracker(model_dir, tau=tau, threads=threads, precision=precision)
        for note in engine_notes(tracker.engine):
            click.echo(f"{PROG}: note: {note}", err=True)
        choice = precision_choice(tracker.engine)
        outputs = _Outputs(output, json_path, save_video, absent_rows)
        try:
            run, stats, scores, written = _track_and_write(
                source, tracker, init_box, outputs, max_frames, quiet, gt_boxes,
                {"video": video, "model": str(model_dir),
                 "precision": choice.precision if choice else precision,
                 "precision_choice": choice.to_dict() if choice else None},
            )
        except BaseException:
            outputs.discard()
            raise
        if choice is not None:
            click.echo(choice.summary())
        _print_summary(source, model_dir, stats, scores, written)
    if run.interrupted:
        click.echo(
            f"{PROG}: interrupted after {len(run.entries)} frames; kept what was tracked",
            err=True,
        )
        sys.exit(130)
