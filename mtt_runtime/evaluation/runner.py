"""Run trackers over a dataset's sequences on a backend, and write pysot results.

:func:`run_dataset` tracks every sequence of a dataset with one tracker factory;
:func:`run_grid` with several (a sweep's settings), all as tasks of one run, so a backend
keeps every worker busy across settings. Where the tasks run is the backend's business
(:mod:`.backend`: this machine's processes by default, or a Ray cluster); results go to
``<results>/<sequence>.txt`` as each sequence finishes, written here, atomically, whichever
backend tracked them, with the tracker's presence per frame in
``<results>/presence/<sequence>.txt`` where it reports presence (:mod:`.presence_files`; an
older file there is removed where it does not). A progress bar on stderr counts sequences and
frames. A sequence that failed on every attempt is left out of the results and listed in
:attr:`DatasetRun.skipped`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from mtt_runtime.atomic_output import write_text
from mtt_runtime.errors import InputError

from .backend import Backend, Task, default_workers
from .datasets import Dataset
from .local_backend import LocalBackend
from .presence_files import presence_file, run_presence, write_presence

# Re-exported: the names callers have always imported from here.
from .tracking import (  # noqa: F401
    MttFactory,
    SequenceRun,
    SequenceTracker,
    TrackerFactory,
    track_sequence,
)

__all__ = [
    "DatasetRun",
    "MttFactory",
    "Progress",
    "SequenceRun",
    "SequenceTracker",
    "TrackerFactory",
    "default_workers",
    "format_result_line",
    "memory_update_rate",
    "run_dataset",
    "run_fps",
    "run_grid",
    "track_sequence",
    "write_result",
]
# Without a terminal (logs, CI) the progress is one line this often, not a redrawn bar.
_LOG_EVERY_S = 10.0


@dataclass(frozen=True)
class DatasetRun(Mapping[str, SequenceRun]):
    """One factory over a dataset: its runs by sequence name, in the dataset's order (it is a
    mapping of them), ``skipped`` sequence name -> the error of its last attempt, ``workers``
    how many sequences ran at once at most."""

    runs: dict[str, SequenceRun]
    skipped: dict[str, str] = field(default_factory=dict)
    workers: int = 1

    def __getitem__(self, name: str) -> SequenceRun:
        return self.runs[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def scored(self, dataset: Dataset) -> Dataset:
        """``dataset`` without the sequences that failed; they join its ``skipped`` with the
        error, as sequences its layout could not read do."""
        if not self.skipped:
            return dataset
        skipped = {**dataset.skipped,
                   **{n: f"failed on every attempt: {e}" for n, e in self.skipped.items()}}
        kept = tuple(s for s in dataset.sequences if s.name not in self.skipped)
        return dataclasses.replace(dataset, sequences=kept, skipped=skipped)


def run_fps(runs: Mapping[str, SequenceRun]) -> float | None:
    """Frames per second over all sequences: tracked frames / seconds in ``update``."""
    seconds = sum(r.seconds for r in runs.values())
    return sum(r.tracked for r in runs.values()) / seconds if seconds > 0 else None


def memory_update_rate(runs: Mapping[str, SequenceRun]) -> float | None:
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


# -- the run ---------------------------------------------------------------------------------


@dataclass
class _RunEvents:
    """The backend's reports turned into result files, runs and the progress bar."""

    folders: list[Path]
    bar: Progress | None
    runs: list[dict[str, SequenceRun]]
    skipped: list[dict[str, str]]
    credited: dict[int, int] = field(default_factory=dict)  # frames shown, per task key
    ended: set[int] = field(default_factory=set)

    def frames(self, task: Task, frames: int) -> None:
        if task.key in self.ended:  # a count that arrived after its result
            return
        delta = frames - self.credited.get(task.key, 0)
        self.credited[task.key] = frames
        if self.bar and delta:
            self.bar.add_frames(delta)

    def done(self, task: Task, run: SequenceRun) -> None:
        folder = self.folders[task.factory]
        write_result(folder / f"{run.name}.txt", run.boxes)
        presence = run_presence(run)
        if presence is not None:
            write_presence(presence_file(folder, run.name), presence)
        else:  # an earlier tracker's file would be read as this one's
            presence_file(folder, run.name).unlink(missing_ok=True)
        self.runs[task.factory][run.name] = run
        self._end(task, task.sequence.frames)

    def failed(self, task: Task, error: str) -> None:
        self.skipped[task.factory][task.sequence.name] = error
        if self.bar:  # its frames will never be tracked
            self.bar.total_frames = max(1, self.bar.total_frames - task.sequence.frames)
        self._end(task, 0)

    def _end(self, task: Task, frames: int) -> None:
        self.frames(task, frames)
        self.ended.add(task.key)
        if self.bar:
            self.bar.finish_sequence()


def _make_folder(path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create folder ({exc.strerror or exc})") from None
    return out


def run_grid(
    dataset: Dataset,
    factories: Sequence[TrackerFactory],
    results_dirs: Sequence[str | os.PathLike[str]],
    backend: Backend | None = None,
    progress: bool | TextIO = True,
    label: str | None = None,
) -> list[DatasetRun]:
    """Track every sequence of ``dataset`` with every factory, factory ``i``'s results into
    ``results_dirs[i]``; one :class:`DatasetRun` per factory.

    ``backend``: where the tasks run (default: a local pool, one process per core). Each
    factory's sequences go longest first, so the last sequences to end are short ones.
    """
    if len(factories) != len(results_dirs) or not factories:
        raise ValueError("one results folder per factory, and at least one factory")
    folders = [_make_folder(d) for d in results_dirs]
    backend = backend or LocalBackend()
    longest_first = sorted(dataset.sequences, key=lambda s: -s.frames)
    tasks = [Task(key, index, seq) for key, (index, seq) in
             enumerate((i, s) for i in range(len(factories)) for s in longest_first)]
    bar: Progress | None = None
    if progress:
        stream = progress if not isinstance(progress, bool) else None
        total = sum(t.sequence.frames for t in tasks)
        bar = Progress(label or factories[0].name, len(tasks), total, stream)
    events = _RunEvents(folders, bar, [{} for _ in factories], [{} for _ in factories])
    workers = backend.run(factories, tasks, events)
    order = [s.name for s in dataset.sequences]
    return [
        DatasetRun({n: runs[n] for n in order if n in runs},
                   {n: skipped[n] for n in order if n in skipped}, workers)
        for runs, skipped in zip(events.runs, events.skipped, strict=True)
    ]


def run_dataset(
    dataset: Dataset,
    factory: TrackerFactory,
    results_dir: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool | TextIO = True,
    backend: Backend | None = None,
) -> DatasetRun:
    """Track every sequence of ``dataset``; write ``results_dir/<sequence>.txt`` for each.

    ``workers``: processes of the default local backend (default: one per core; 1 runs in
    this process); ``backend`` another backend instead. With several workers the factory is
    called once here first, so a bad model fails at once with its own one-line error. A
    sequence that cannot be tracked (a video it cannot read, a first box outside its frame)
    is listed in the result's ``skipped`` with its error, and the others go on.
    """
    if backend is not None and workers is not None:
        raise ValueError("give workers or a backend, not both")
    return run_grid(dataset, [factory], [results_dir], backend or LocalBackend(workers),
                    progress)[0]
