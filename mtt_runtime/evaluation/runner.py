"""Run a tracker over a dataset's sequences, one process per core, and write pysot results.

One-pass evaluation: each sequence's tracker is initialised on the first frame's ground-truth box
and then runs to the end without help; the first result line is that box (pysot's convention),
then one predicted box per frame. Results go to ``<results>/<sequence>.txt`` as each sequence
finishes (atomic: temp name, then rename).

Parallelism: sequences are spread over ``workers`` processes; each builds its tracker once and
runs onnxruntime with one intra-op thread (and OpenCV with one thread), so N processes use N
cores without oversubscription, and the FPS each reports is that of one core. Processes are
started with 'spawn': the parent may have loaded libraries (torch in the tests, OpenMP) that a
fork would copy in an unsafe state. A progress bar on stderr counts sequences and frames.

A tracker is given as a *factory*: a picklable object whose call returns something with
``init(frame, box)`` and ``update(frame) -> box`` (:class:`SequenceTracker`); the rival OpenCV
trackers in ``benchmarks/rivals.py`` run through the same code as MT-Track.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import queue as queue_module
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TextIO

import cv2
import numpy as np

from mtt_runtime.atomic_output import write_text
from mtt_runtime.crop import box_problem
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.video import open_source

from .datasets import Dataset
from .datasets import Sequence as DatasetSequence

Box = tuple[float, float, float, float]
# Workers report frames in batches: one message per frame would cost more than tracking tiny
# frames; a sequence's last batch is sent when it ends.
_REPORT_EVERY = 10
# Without a terminal (logs, CI) the progress is one line this often, not a redrawn bar.
_LOG_EVERY_S = 10.0


class SequenceTracker(Protocol):
    def init(self, frame: np.ndarray, box: Box) -> None: ...

    def update(self, frame: np.ndarray) -> Box: ...


class TrackerFactory(Protocol):
    """Picklable; ``name`` labels results; calling it builds one tracker (once per process)."""

    name: str

    def __call__(self) -> SequenceTracker: ...


class _MttSequenceTracker:
    def __init__(self, model_dir: str, tau: float | None, memory_update: bool) -> None:
        from mtt_runtime.tracker import Tracker

        self._tracker = Tracker(model_dir, tau=tau, threads=1, memory_update=memory_update)
        self.memory_updates = 0  # of the current sequence: how often the tau rule fired

    def init(self, frame: np.ndarray, box: Box) -> None:
        self._tracker.init(frame, box)
        self.memory_updates = 0

    def update(self, frame: np.ndarray) -> Box:
        result = self._tracker.update(frame)
        self.memory_updates += result.memory_updated
        return result.box


@dataclass(frozen=True)
class MttFactory:
    """MT-Track on an exported model folder, one onnxruntime thread."""

    model_dir: str
    tau: float | None = None
    name: str = "MT-Track"
    memory_update: bool = True  # False: the tau rule never fires

    def __call__(self) -> SequenceTracker:
        return _MttSequenceTracker(self.model_dir, self.tau, self.memory_update)


@dataclass(frozen=True)
class SequenceRun:
    """One sequence's result: ``boxes`` (F, 4), ``seconds`` spent in ``update`` calls,
    ``tracked`` frames updated (all but the first), ``bad_frames`` that could not be decoded
    (the previous box is repeated for them), ``memory_updates`` the frames on which MT-Track's
    tau rule updated its template memory (None for trackers without one)."""

    name: str
    boxes: np.ndarray
    seconds: float
    tracked: int
    bad_frames: int = 0
    memory_updates: int | None = None

    @property
    def fps(self) -> float | None:
        return self.tracked / self.seconds if self.seconds > 0 else None


# -- one sequence (runs in a worker, or in-process with one worker) ---------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(factory: TrackerFactory, reports: Any) -> None:
    """Pool initializer: build the tracker once. An error is kept and raised by the first task:
    an exception escaping an initializer makes multiprocessing restart the worker forever."""
    cv2.setNumThreads(1)
    _WORKER.clear()
    _WORKER["report"] = reports.put if reports is not None else None
    try:
        _WORKER["tracker"] = factory()
    except Exception as exc:  # handed to the parent by the first task
        _WORKER["error"] = exc


def _run_one(seq: DatasetSequence) -> SequenceRun:
    if "error" in _WORKER:
        raise _WORKER["error"]
    return track_sequence(_WORKER["tracker"], seq, _WORKER.get("report"))


def track_sequence(
    tracker: SequenceTracker,
    seq: DatasetSequence,
    report: Callable[[tuple[str, int]], None] | None = None,
) -> SequenceRun:
    """One-pass run of ``tracker`` over ``seq``; ``report((name, frames))`` counts progress."""
    gt = seq.ground_truth()
    n = len(gt)
    boxes = np.empty((n, 4), dtype=np.float64)
    bad: set[int] = set()

    def skipped(index: int, reason: str) -> None:
        bad.add(index)

    seconds = 0.0
    tracked = 0
    unreported = 0
    with open_source(seq.source, on_bad_frame=skipped) as source:
        last = -1
        for frame in source:
            if frame.index >= n:  # more frames than ground truth: the rest is not scored
                break
            if last < 0:
                init = tuple(float(v) for v in gt[0])
                problem = box_problem(init, frame.image.shape)
                if problem:
                    raise InputError(f"first ground-truth box: {problem}")
                tracker.init(frame.image, init)  # type: ignore[arg-type]
                # Normally frame 0; if the first frames were undecodable, the init box stands
                # for them too.
                boxes[: frame.index + 1] = init
            else:
                boxes[last + 1 : frame.index] = boxes[last]  # undecodable frames in between
                start = time.perf_counter()
                box = tracker.update(frame.image)
                seconds += time.perf_counter() - start
                tracked += 1
                boxes[frame.index] = box
            last = frame.index
            unreported += 1
            if report is not None and unreported >= _REPORT_EVERY:
                report((seq.name, unreported))
                unreported = 0
    if last < n - 1:  # the source ended early (truncated video): hold the last box
        boxes[last + 1 :] = boxes[last]
        bad.update(range(last + 1, n))
    if report is not None:
        report((seq.name, unreported + max(n - 1 - last, 0)))
    return SequenceRun(seq.name, boxes, seconds, tracked, len({i for i in bad if i < n}),
                       getattr(tracker, "memory_updates", None))


def memory_update_rate(runs: dict[str, SequenceRun]) -> float | None:
    """Fraction of tracked frames on which the tau rule updated the memory (None: no counts)."""
    counted = [r for r in runs.values() if r.memory_updates is not None]
    tracked = sum(r.tracked for r in counted)
    if not counted or tracked == 0:
        return None
    return sum(r.memory_updates or 0 for r in counted) / tracked


# -- results ---------------------------------------------------------------------------------


def format_result_line(box: np.ndarray) -> str:
    """``x,y,w,h`` with 4 decimals (sub-pixel boxes survive a round trip to 1e-4 px)."""
    return ",".join("nan" if not math.isfinite(v) else f"{v:.4f}" for v in box)


def write_result(path: Path, boxes: np.ndarray) -> None:
    write_text(path, "".join(format_result_line(b) + "\n" for b in boxes), "result")


# -- progress --------------------------------------------------------------------------------


class Progress:
    """``[#####.....] 3/10 sequences  1234/5678 frames  45.6 fps`` on one redrawn stderr line
    (a line every 10 s without a terminal)."""

    def __init__(self, label: str, sequences: int, frames: int, stream: TextIO | None = None):
        self.label = label
        self.total_sequences = sequences
        self.total_frames = max(frames, 1)
        self.sequences = 0
        self.frames = 0
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.started = time.perf_counter()
        self._last_log = -math.inf

    def add_frames(self, count: int) -> None:
        self.frames += count
        self._draw()

    def finish_sequence(self) -> None:
        self.sequences += 1
        self._draw(force=self.sequences == self.total_sequences)

    def _line(self) -> str:
        done = min(self.frames / self.total_frames, 1.0)
        bar = "#" * round(20 * done) + "." * (20 - round(20 * done))
        elapsed = time.perf_counter() - self.started
        rate = self.frames / elapsed if elapsed > 0 else 0.0
        return (
            f"{self.label}: [{bar}] {self.sequences}/{self.total_sequences} sequences  "
            f"{self.frames}/{self.total_frames} frames  {rate:.1f} frames/s"
        )

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.tty:
            end = "\n" if force else ""
            self.stream.write("\r" + self._line() + end)
            self.stream.flush()
        elif force or now - self._last_log >= _LOG_EVERY_S:
            self._last_log = now
            self.stream.write(self._line() + "\n")
            self.stream.flush()


# -- the dataset -----------------------------------------------------------------------------


def default_workers() -> int:
    """One process per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_dataset(
    dataset: Dataset,
    factory: TrackerFactory,
    results_dir: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool | TextIO = True,
    failed: dict[str, str] | None = None,
) -> dict[str, SequenceRun]:
    """Track every sequence of ``dataset``; write ``results_dir/<sequence>.txt`` for each.

    ``workers``: processes (default: one per core; 1 runs in this process). The factory is
    called once here first, so a bad model fails at once with its own one-line error.
    ``failed``: where given, a sequence that cannot be tracked (an unreadable video, a first
    box outside its frame: an MttError) is recorded there, name -> message, and the others
    go on; otherwise its error ends the run.
    """
    out = Path(results_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create folder ({exc.strerror or exc})") from None
    sequences: Sequence[DatasetSequence] = dataset.sequences
    count = max(1, min(workers or default_workers(), len(sequences)))
    bar: Progress | None = None
    if progress:
        stream = progress if not isinstance(progress, bool) else None
        total = sum(s.frames for s in sequences)
        bar = Progress(f"{factory.name}", len(sequences), total, stream)
    runs: dict[str, SequenceRun] = {}

    def done(name: str, result: Callable[[], SequenceRun]) -> None:
        try:
            run = result()
        except MttError as exc:
            if failed is None:
                raise
            failed[name] = str(exc)
        else:
            write_result(out / f"{run.name}.txt", run.boxes)
            runs[run.name] = run
        if bar:
            bar.finish_sequence()

    def frames(message: tuple[str, int]) -> None:
        if bar:
            bar.add_frames(message[1])

    if count == 1:
        previous = cv2.getNumThreads()
        try:
            _init_worker(factory, None)
            if "error" in _WORKER:  # the tracker itself, not one sequence
                raise _WORKER["error"]
            _WORKER["report"] = frames
            for seq in sequences:
                done(seq.name, lambda seq=seq: _run_one(seq))
        finally:
            _WORKER.clear()
            cv2.setNumThreads(previous)
        return runs

    factory()  # fail here, in one line, rather than once per worker
    context = multiprocessing.get_context("spawn")
    reports = context.Queue()
    with context.Pool(count, initializer=_init_worker, initargs=(factory, reports)) as pool:
        pending = {seq.name: pool.apply_async(_run_one, (seq,)) for seq in sequences}
        try:
            while pending:
                try:
                    frames(reports.get(timeout=0.1))
                except queue_module.Empty:
                    pass
                for name in [k for k, r in pending.items() if r.ready()]:
                    done(name, pending.pop(name).get)
            while True:  # counts sent just before the last sequence ended
                try:
                    frames(reports.get_nowait())
                except queue_module.Empty:
                    break
        except MttError:
            pool.terminate()
            raise
    return runs
