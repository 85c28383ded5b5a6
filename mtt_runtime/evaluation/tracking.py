"""One sequence through one tracker: the tracker protocols, MT-Track's factory and the run.

One-pass evaluation: each sequence's tracker is initialised on the first frame's ground-truth box
and then runs to the end without help; the first result box is that box (pysot's convention),
then one predicted box per frame.

A tracker is given as a *factory*: a picklable object whose call returns something with
``init(frame, box)`` and ``update(frame) -> box`` (:class:`SequenceTracker`); the rival OpenCV
trackers in ``benchmarks/rivals.py`` run through the same code as MT-Track. Factories are built
where the sequences run (a worker process, a cluster node), so they carry paths, not trackers.

A tracker may also say whether the target is in view: after each ``update`` its ``presence``
attribute is that frame's (decision, score) (:class:`PresenceReporting`). The run records both
per frame (frame 0, the init: present, no score); a tracker without the attribute reports
nothing, and its run's ``present`` and ``presence`` are None.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mtt_runtime.crop import box_problem
from mtt_runtime.errors import InputError
from mtt_runtime.frontends.video import open_source

from .datasets import Sequence as DatasetSequence

Box = tuple[float, float, float, float]
# Workers report frames in batches: one message per frame would cost more than tracking tiny
# frames; a sequence's last batch is sent when it ends.
REPORT_EVERY = 10


class SequenceTracker(Protocol):
    def init(self, frame: np.ndarray, box: Box) -> None: ...

    def update(self, frame: np.ndarray) -> Box: ...


class PresenceReporting(SequenceTracker, Protocol):
    """A tracker that says, after each ``update``, whether the target is in view on that frame
    and the score that says it (higher: more likely present; NaN: it gives none)."""

    presence: tuple[bool, float]


class TrackerFactory(Protocol):
    """Picklable; ``name`` labels results; calling it builds one tracker (once per process)."""

    name: str

    def __call__(self) -> SequenceTracker: ...


class _MttSequenceTracker:
    def __init__(self, factory: MttFactory) -> None:
        from mtt_runtime.tracker import Tracker

        self._tracker = Tracker(factory.model_dir, tau=factory.tau, threads=factory.threads,
                                memory_update=factory.memory_update,
                                precision=factory.precision, constants=dict(factory.constants))
        self.memory_updates = 0  # of the current sequence: how often the tau rule fired
        self.presence: tuple[bool, float] = (True, float("nan"))  # of the last update

    def init(self, frame: np.ndarray, box: Box) -> None:
        self._tracker.init(frame, box)
        self.memory_updates = 0
        self.presence = (True, float("nan"))

    def update(self, frame: np.ndarray) -> Box:
        result = self._tracker.update(frame)
        self.memory_updates += result.memory_updated
        self.presence = (bool(result.present), float(result.presence))
        return result.box


@dataclass(frozen=True)
class MttFactory:
    """MT-Track on an exported model folder, one engine thread per process by default.

    ``constants``: (name, value) pairs overriding the manifest's tunable tracking constants (a
    tuple, so the factory stays hashable and picklable).
    """

    model_dir: str
    tau: float | None = None
    name: str = "MT-Track"
    memory_update: bool = True  # False: the tau rule never fires
    constants: tuple[tuple[str, float], ...] = ()
    threads: int = 1
    precision: str = "fp32"  # fp32 | bf16 | int8

    def __call__(self) -> SequenceTracker:
        return _MttSequenceTracker(self)

    def shipped_folder(self) -> str | None:
        """The folder a remote worker needs a copy of (the exported model)."""
        return self.model_dir

    def at_folder(self, folder: str) -> MttFactory:
        """The same tracker on a copy of the model at ``folder``."""
        return dataclasses.replace(self, model_dir=folder)


@dataclass(frozen=True)
class SequenceRun:
    """One sequence's result: ``boxes`` (F, 4), ``seconds`` spent in ``update`` calls,
    ``tracked`` frames updated (all but the first), ``bad_frames`` that could not be decoded
    (the previous box is repeated for them), ``memory_updates`` the frames on which MT-Track's
    tau rule updated its template memory (None for trackers without one), and, from a tracker
    that reports presence (:class:`PresenceReporting`), ``present`` (F,) its decision per frame
    and ``presence`` (F,) its score (None from one that does not)."""

    name: str
    boxes: np.ndarray
    seconds: float
    tracked: int
    bad_frames: int = 0
    memory_updates: int | None = None
    present: np.ndarray | None = None
    presence: np.ndarray | None = None

    @property
    def fps(self) -> float | None:
        return self.tracked / self.seconds if self.seconds > 0 else None


def track_sequence(
    tracker: SequenceTracker,
    seq: DatasetSequence,
    report: Callable[[tuple[str, int]], None] | None = None,
) -> SequenceRun:
    """One-pass run of ``tracker`` over ``seq``; ``report((name, frames))`` counts progress."""
    gt = seq.ground_truth()
    n = len(gt)
    boxes = np.empty((n, 4), dtype=np.float64)
    present = np.ones(n, dtype=bool)
    scores = np.full(n, np.nan)
    reports = False  # whether the tracker said anything of the target's presence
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
                present[last + 1 : frame.index] = present[last]
                scores[last + 1 : frame.index] = scores[last]
                start = time.perf_counter()
                box = tracker.update(frame.image)
                seconds += time.perf_counter() - start
                tracked += 1
                boxes[frame.index] = box
                said = getattr(tracker, "presence", None)
                if said is not None:
                    reports = True
                    present[frame.index], scores[frame.index] = bool(said[0]), float(said[1])
            last = frame.index
            unreported += 1
            if report is not None and unreported >= REPORT_EVERY:
                report((seq.name, unreported))
                unreported = 0
    if last < n - 1:  # the source ended early (truncated video): hold the last box
        boxes[last + 1 :] = boxes[last]
        present[last + 1 :], scores[last + 1 :] = present[last], scores[last]
        bad.update(range(last + 1, n))
    if report is not None:
        report((seq.name, unreported + max(n - 1 - last, 0)))
    return SequenceRun(seq.name, boxes, seconds, tracked, len({i for i in bad if i < n}),
                       getattr(tracker, "memory_updates", None),
                       present if reports else None, scores if reports else None)
