"""Where training batches come from: made in this process, or in a worker process so that the
cores do the network's math while the next batch is cut.

Both make the same batches for the same seed: the worker runs the very loop the in-process
source runs (draw a batch, refresh the pool), one batch ahead or more, and hands the arrays over
a queue. The worker uses no torch and one OpenCV thread, so it takes one core at most.
"""

from __future__ import annotations

import multiprocessing
import queue as queue_module
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.errors import MttError

from .train_data import Batch, SequencePool, TrainConfig, sample_batch

# Long enough for a slow first batch (a pool of clips is rendered first), short enough that a
# dead worker is noticed while the user still watches.
_WORKER_TIMEOUT_S = 600.0


class BatchSource(Protocol):
    def next(self) -> Batch: ...

    def close(self) -> None: ...


class InProcessBatches:
    """Batches cut in this process, between the network's steps."""

    def __init__(self, cfg: TrainConfig, constants: TrackingConstants, seed: int) -> None:
        self.cfg, self.constants = cfg, constants
        self.pool = SequencePool(cfg, np.random.default_rng(seed))

    def next(self) -> Batch:
        batch = sample_batch(self.pool, self.cfg, self.constants)
        self.pool.refresh()
        return batch

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class _WorkerFailed:
    message: str


def _to_arrays(batch: Batch) -> tuple[np.ndarray, ...]:
    return (batch.template.numpy(), batch.search.numpy(), batch.roi_centers.numpy(),
            batch.target.numpy())


def _worker_loop(cfg: TrainConfig, constants: TrackingConstants, seed: int,
                 out: Any) -> None:
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    try:
        source = InProcessBatches(cfg, constants, seed)
        while True:
            out.put(_to_arrays(source.next()))
    except Exception as exc:  # handed to the trainer, which stops with it in one line
        out.put(_WorkerFailed(f"{type(exc).__name__}: {exc}"))


class WorkerBatches:
    """Batches cut by a worker process, ``prefetch`` of them ahead of the network."""

    def __init__(self, cfg: TrainConfig, constants: TrackingConstants, seed: int,
                 prefetch: int = 2) -> None:
        # spawn, not fork: a forked copy of a process whose torch threads are running can hang.
        context = multiprocessing.get_context("spawn")
        self._queue = context.Queue(maxsize=prefetch)
        self._process = context.Process(target=_worker_loop, args=(cfg, constants, seed,
                                                                   self._queue), daemon=True)
        self._process.start()

    def next(self) -> Batch:
        while True:
            try:
                item = self._queue.get(timeout=5.0)
                break
            except queue_module.Empty:
                if not self._process.is_alive():
                    raise MttError("the training data worker stopped "
                                   f"(exit code {self._process.exitcode})") from None
        if isinstance(item, _WorkerFailed):
            raise MttError(f"the training data worker failed: {item.message}")
        template, search, rois, target = (torch.from_numpy(a) for a in item)
        return Batch(template, search, rois, target)

    def close(self) -> None:
        if self._process.is_alive():
            self._process.terminate()
        self._process.join(timeout=10)
        self._queue.close()


def make_batch_source(cfg: TrainConfig, constants: TrackingConstants, seed: int,
                      worker: bool) -> BatchSource:
    """The source ``cfg`` asks for: a worker process, or this process."""
    factory: Callable[..., BatchSource] = WorkerBatches if worker else InProcessBatches
    return factory(cfg, constants, seed)
