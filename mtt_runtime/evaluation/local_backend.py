"""The local backend: sequences in this process (one worker) or in a pool of processes.

Each worker process builds its trackers itself and runs onnxruntime with one intra-op thread
(and OpenCV with one thread), so N processes use N cores without oversubscription, and the FPS
each reports is that of one core. Processes are started with 'spawn': the parent may have
loaded libraries (torch in the tests, OpenMP) that a fork would copy in an unsafe state.

The pool is ours rather than ``multiprocessing.Pool``: that one never completes a task whose
worker died, and ``concurrent.futures`` breaks the whole pool. Here each worker has its own
pipe, so the parent knows which task a dead worker held, starts a new worker and tries the task
once more.
"""

from __future__ import annotations

import collections
import multiprocessing
import signal
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any

import cv2

from mtt_runtime.errors import MttError

from .backend import (
    ATTEMPTS,
    Task,
    TaskEvents,
    TrackerCache,
    check_factories,
    default_workers,
    describe_failure,
)
from .tracking import TrackerFactory

# How long the parent waits for a message before looking at its workers again.
_POLL_S = 0.5
_STOP_S = 5.0


def _user_error(exc: MttError) -> MttError:
    """``exc`` if it survives a pickle round trip (a subclass with its own arguments may
    not), else a plain MttError with its message."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return MttError(str(exc))
    return exc


def _worker_main(conn: Connection, factories: Sequence[TrackerFactory]) -> None:
    """A worker process: tasks in, ("frames" | "done" | "error" | "user_error", key, value)
    out, until the parent sends None or goes away."""
    cv2.setNumThreads(1)
    cache = TrackerCache()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return

        def report(frames: int, key: int = task.key) -> None:
            conn.send(("frames", key, frames))

        message: tuple[str, int, Any]
        try:
            run = cache.run(task.factory, factories[task.factory], task.sequence, report)
        except MttError as exc:
            message = ("user_error", task.key, _user_error(exc))
        except Exception as exc:
            message = ("error", task.key, describe_failure(exc))
        else:
            message = ("done", task.key, run)
        conn.send(message)


def _death(process: BaseProcess) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        try:
            return f"worker process killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"worker process killed by signal {-code}"
    return f"worker process died (exit code {code})"


@dataclass
class _Slot:
    process: BaseProcess
    conn: Connection
    task: Task | None = None


@dataclass
class _Attempts:
    """Failed attempts per task key; whether a task gets another."""

    limit: int
    failures: collections.Counter[int] = field(default_factory=collections.Counter)

    def another(self, task: Task) -> bool:
        self.failures[task.key] += 1
        return self.failures[task.key] < self.limit


class LocalBackend:
    """``workers`` processes on this machine (default: one per core; 1 runs in this process)."""

    name = "local"

    def __init__(self, workers: int | None = None, attempts: int = ATTEMPTS) -> None:
        self.workers = workers
        self.attempts = attempts

    def describe(self) -> dict[str, object]:
        return {"backend": self.name}

    def run(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
            events: TaskEvents) -> int:
        count = max(1, min(self.workers or default_workers(), len(tasks)))
        if count == 1:
            self._run_here(factories, tasks, events)
        else:
            check_factories(factories)
            _Pool(count, factories, self.attempts).run(tasks, events)
        return count

    def _run_here(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
                  events: TaskEvents) -> None:
        previous = cv2.getNumThreads()
        cv2.setNumThreads(1)
        cache = TrackerCache()
        attempts = _Attempts(self.attempts)
        try:
            for task in tasks:
                while True:
                    try:
                        run = cache.run(task.factory, factories[task.factory], task.sequence,
                                        lambda frames, t=task: events.frames(t, frames))
                    except MttError as exc:  # this sequence's own (a video it cannot read)
                        events.failed(task, str(exc))
                    except Exception as exc:
                        if attempts.another(task):
                            events.frames(task, 0)
                            continue
                        events.failed(task, describe_failure(exc))
                    else:
                        events.done(task, run)
                    break
        finally:
            cv2.setNumThreads(previous)


class _Pool:
    """``count`` worker processes, one task each at a time; a dead one is replaced."""

    def __init__(self, count: int, factories: Sequence[TrackerFactory], attempts: int) -> None:
        self.count = count
        self.factories = list(factories)
        self.attempts = _Attempts(attempts)
        self.context = multiprocessing.get_context("spawn")

    def _start(self) -> _Slot:
        parent, child = self.context.Pipe(duplex=True)
        process = self.context.Process(target=_worker_main, args=(child, self.factories),
                                       daemon=True)
        process.start()
        child.close()  # so the parent's end reads EOF once the worker is gone
        return _Slot(process, parent)

    def run(self, tasks: Sequence[Task], events: TaskEvents) -> None:
        queue = collections.deque(tasks)
        slots = [self._start() for _ in range(self.count)]
        try:
            while queue or any(s.task is not None for s in slots):
                for index, slot in enumerate(slots):
                    if slot.task is None and queue:
                        if not slot.process.is_alive():  # died between tasks
                            slots[index] = slot = self._replace(slot)
                        slot.task = queue.popleft()
                        try:
                            slot.conn.send(slot.task)
                        except OSError:  # it died just now: seen as a death below
                            pass
                busy = [s for s in slots if s.task is not None]
                ready = set(wait([s.conn for s in busy] + [s.process.sentinel for s in busy],
                                 timeout=_POLL_S))
                for index, slot in enumerate(slots):
                    if slot.task is not None and (slot.conn in ready
                                                  or slot.process.sentinel in ready):
                        if not self._serve(slot, events, queue):
                            slots[index] = self._replace(slot)
        finally:
            self._stop(slots)

    def _serve(self, slot: _Slot, events: TaskEvents, queue: collections.deque[Task]) -> bool:
        """Read what ``slot``'s worker sent; False when the worker is gone (its task is tried
        again or reported failed)."""
        try:
            while slot.task is not None and slot.conn.poll():
                kind, key, value = slot.conn.recv()
                task = slot.task
                if key != task.key:
                    continue
                if kind == "frames":
                    events.frames(task, value)
                    continue
                slot.task = None
                if kind == "done":
                    events.done(task, value)
                elif kind == "user_error":  # not retried: it would fail the same way again
                    events.failed(task, str(value))
                else:
                    self._fail(task, value, events, queue)
        except (EOFError, OSError):
            pass
        else:
            if slot.process.is_alive():
                return True
        slot.process.join(_STOP_S)
        if slot.task is not None:
            task, slot.task = slot.task, None
            self._fail(task, _death(slot.process), events, queue)
        return False

    def _fail(self, task: Task, error: str, events: TaskEvents,
              queue: collections.deque[Task]) -> None:
        if self.attempts.another(task):
            events.frames(task, 0)
            queue.appendleft(task)  # next, while its worker's neighbours are still busy
        else:
            events.failed(task, error)

    def _replace(self, slot: _Slot) -> _Slot:
        slot.conn.close()
        if slot.process.is_alive():
            slot.process.terminate()
        slot.process.join(_STOP_S)
        return self._start()

    def _stop(self, slots: list[_Slot]) -> None:
        for slot in slots:
            try:
                slot.conn.send(None)
            except OSError:
                pass
        for slot in slots:
            slot.process.join(_STOP_S if slot.task is None else 0)
            if slot.process.is_alive():  # stopped mid-task (an error, Ctrl-C)
                slot.process.terminate()
                slot.process.join(_STOP_S)
            slot.conn.close()
