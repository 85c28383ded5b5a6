"""Where sequences run: the small interface between the run loop and a backend, and the code
every backend's workers share.

The run loop (:func:`mtt_runtime.evaluation.runner.run_grid`) makes one :class:`Task` per
(tracker factory, sequence) and hands them all to a :class:`Backend`, which runs them wherever
it runs things (this process, a pool of processes on this machine, a Ray cluster) and calls back
into the loop, in the calling process, as frames are tracked and tasks end. The loop alone
writes result files, so they are the same whichever backend tracked them.

Faults: an attempt fails when its worker dies or it raises something other than an
:class:`MttError`; a failed task is tried again, :data:`ATTEMPTS` times in all, and then
reported failed with its last error (the run goes on). An ``MttError`` is the user's to fix
(a missing frame folder, a bad model): it stops the run with its one line.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Protocol

from mtt_runtime.errors import MttError

from .datasets import Sequence as DatasetSequence
from .tracking import SequenceRun, SequenceTracker, TrackerFactory, track_sequence

# A sequence is tried at most this often: once, and once more after a fault.
ATTEMPTS = 2


@dataclass(frozen=True)
class Task:
    """One sequence under one tracker: ``key`` its place in the run, ``factory`` an index into
    the run's factories."""

    key: int
    factory: int
    sequence: DatasetSequence


class TaskEvents(Protocol):
    """What a backend reports, always in the process that called :meth:`Backend.run`."""

    def frames(self, task: Task, frames: int) -> None:
        """``frames`` of ``task`` tracked so far by its current attempt (a retry starts at 0)."""

    def done(self, task: Task, run: SequenceRun) -> None: ...

    def failed(self, task: Task, error: str) -> None:
        """``task`` failed on its last attempt; ``error`` is one line."""


class Backend(Protocol):
    name: str

    def run(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
            events: TaskEvents) -> int:
        """Run every task, reporting to ``events``; returns how many ran at once at most.
        An :class:`MttError` from a task stops the run and is raised here."""
        ...

    def describe(self) -> dict[str, object]:
        """What summary.json records about where the run ran."""
        ...


def default_workers() -> int:
    """One process per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_factories(factories: Sequence[TrackerFactory]) -> None:
    """Build each tracker once here: a bad model fails at once in one line, rather than once
    per worker."""
    for factory in factories:
        factory()


def describe_failure(exc: BaseException) -> str:
    """``Type: first line of the message``: a failed attempt's error in one line."""
    message = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {message[0]}" if message else type(exc).__name__


class TrackerCache:
    """The trackers a worker built, by key, the ``keep`` used last kept: a worker of a sweep
    moves from one setting to the next, and each tracker holds its model's sessions."""

    def __init__(self, keep: int = 2) -> None:
        self.keep = keep
        self._trackers: OrderedDict[Hashable, SequenceTracker] = OrderedDict()

    def tracker(self, key: Hashable, build: Callable[[], SequenceTracker]) -> SequenceTracker:
        if key in self._trackers:
            self._trackers.move_to_end(key)
        else:
            self._trackers[key] = build()
            while len(self._trackers) > self.keep:
                self._trackers.popitem(last=False)
        return self._trackers[key]

    def forget(self, key: Hashable) -> None:
        """Drop a tracker that raised: its state is not to be trusted."""
        self._trackers.pop(key, None)

    def run(self, key: Hashable, build: Callable[[], SequenceTracker], sequence: DatasetSequence,
            report: Callable[[int], None] | None = None) -> SequenceRun:
        """Track ``sequence``; ``report(frames so far)`` as it goes."""
        tracker = self.tracker(key, build)
        so_far = 0

        def relay(message: tuple[str, int]) -> None:
            nonlocal so_far
            so_far += message[1]
            if report is not None:
                report(so_far)

        try:
            return track_sequence(tracker, sequence, relay)
        except MttError:
            raise
        except Exception:
            self.forget(key)
            raise
