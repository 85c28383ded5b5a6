"""The tracking state machine: one frame through crop, the graphs, decoding and the tau rule.

Per target and frame (``Tracker.advance``):
  crop the search region around the last centre, led by ``motion_lead`` times the last step and
  widened to ``search_per_step`` times that step's length when this is larger ->
  temporal-correlation step -> mutual-transformer step -> decode the heads and select a box ->
  move the target -> tau rule: if the confidence beats tau, the region of interest of the
  search feature becomes ``T_prev`` and its descriptor is pushed into the MTF memory.
Several targets in one frame run through each graph as one batch. The functional API
(``start``/``advance``) keeps no state in the tracker, so one ``Tracker`` can serve many threads.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import snapshot
from .constants import TUNABLE_CONSTANTS
from .crop import (
    box_problem,
    box_to_center,
    center_to_box,
    channel_mean,
    crop_into,
    crop_sides,
    frame_problem,
    search_side,
)
from .engine import Engine, StateBatch
from .engine_factory import make_engine
from .heads import decode_heads, hanning_window, select_box, update_target
from .memory import push_memory, should_update
from .snapshot import SnapshotError

__all__ = ["STAGES", "Box", "SnapshotError", "TargetState", "TrackResult", "Tracker"]

Box = tuple[float, float, float, float]
STAGES = ("crop", "temporal_correlation", "mutual_transformer", "decode_update")


@dataclass
class TargetState:
    """Everything one target's next frame depends on (arrays without the batch axis)."""

    center: np.ndarray  # (2,) cx, cy in frame pixels
    size: np.ndarray  # (2,) w, h in frame pixels
    backbone: tuple[np.ndarray, ...]
    template: np.ndarray
    memory: np.ndarray
    previous: np.ndarray
    history: np.ndarray
    frames: int = 0  # frames tracked since init
    # (2,) the centre's displacement on the last frame, frame pixels (zero after init)
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def step_length(self) -> float:
        """How far the centre moved on the last frame, frame pixels."""
        return float(np.hypot(self.velocity[0], self.velocity[1]))

    def copy(self) -> TargetState:
        return replace(
            self,
            center=self.center.copy(),
            velocity=self.velocity.copy(),
            size=self.size.copy(),
            backbone=tuple(b.copy() for b in self.backbone),
            template=self.template.copy(),
            memory=self.memory.copy(),
            previous=self.previous.copy(),
            history=self.history.copy(),
        )

    def to_bytes(self) -> bytes:
        """A self-contained, checksummed snapshot (no pickle); ``from_bytes`` restores it."""
        arrays = {
            "center": self.center,
            "size": self.size,
            "template": self.template,
            "memory": self.memory,
            "previous": self.previous,
            "history": self.history,
            "frames": np.array(self.frames),
            "velocity": self.velocity,
        }
        arrays.update({f"backbone{i}": b for i, b in enumerate(self.backbone)})
        return snapshot.encode(arrays)

    @classmethod
    def from_bytes(cls, data: bytes) -> TargetState:
        """The state ``to_bytes`` wrote; :class:`SnapshotError` (a ValueError) for bytes that
        are damaged, truncated or not a snapshot."""
        z = snapshot.decode(data)
        n_backbone = sum(1 for k in z if k.startswith("backbone"))
        return cls(
            center=z["center"],
            size=z["size"],
            backbone=tuple(z[f"backbone{i}"] for i in range(n_backbone)),
            template=z["template"],
            memory=z["memory"],
            previous=z["previous"],
            history=z["history"],
            frames=int(z["frames"]),
            velocity=z["velocity"],
        )


@dataclass(frozen=True)
class TrackResult:
    box: Box  # x, y, w, h in frame pixels (0-based)
    confidence: float  # score of the selected cell; compared against tau
    memory_updated: bool
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage, whole frame


class _Scratch(threading.local):
    """Per-thread crop buffers, reused across frames (no allocation per frame)."""

    def __init__(self) -> None:
        self.buffers: dict[tuple[int, int], np.ndarray] = {}

    def get(self, n: int, size: int) -> np.ndarray:
        buf = self.buffers.get((n, size))
        if buf is None:
            buf = self.buffers[(n, size)] = np.empty((n, 3, size, size), np.float32)
        return buf


class Tracker:
    """MT-Track on an :class:`Engine` (by default the exported graphs of a model folder).

    Single target: ``init(frame, box)`` then ``update(frame)``. Several targets batched:
    ``init_many`` / ``update_many``. Explicit state, thread-safe: ``start`` / ``advance``.
    """

    def __init__(
        self,
        model: str | Path | Engine,
        tau: float | None = None,
        threads: int = 0,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        optimization: str = "all",
        memory_update: bool = True,
        precision: str = "fp32",
        constants: Mapping[str, float] | None = None,
    ) -> None:
        """``tau`` overrides the model's threshold; ``memory_update=False`` turns the tau rule
        off (the template memory keeps the first frame's descriptor: the paper's ablation).
        ``precision`` (fp32 | bf16 | int8) and ``threads`` pick the engine of a model folder
        (``make_engine``); both raise ValueError when out of range. ``constants`` overrides
        tunable tracking constants (``TUNABLE_CONSTANTS``) of the manifest for this tracker
        only; ValueError names a constant that is not tunable or a value out of its bounds."""
        if isinstance(model, (str, os.PathLike)):
            model = make_engine(model, precision=precision, threads=threads,
                                provider=tuple(providers), optimization=optimization)
        self.engine: Engine = model
        overrides = dict(constants or {})
        if tau is not None:
            overrides["tau"] = tau
        fixed = sorted(set(overrides) - set(TUNABLE_CONSTANTS))
        if fixed:  # the network's own constants follow from its graphs
            raise ValueError(f"not a tunable constant: {', '.join(fixed)}")
        self.constants = model.constants.replace(**overrides) if overrides else model.constants
        self.memory_update = memory_update
        self.window = hanning_window(self.constants.score_size)
        self._scratch = _Scratch()
        self.states: list[TargetState] = []

    # ---- stateful convenience API (one caller at a time) ----
    def init(self, frame: np.ndarray, box: Box) -> None:
        self.states = self.start(frame, [box])

    def update(self, frame: np.ndarray) -> TrackResult:
        if len(self.states) != 1:
            raise RuntimeError("call init(frame, box) before update(frame)")
        self.states, results = self.advance(frame, self.states)
        return results[0]

    def init_many(self, frame: np.ndarray, boxes: Sequence[Box]) -> None:
        self.states = self.start(frame, boxes)

    def update_many(self, frame: np.ndarray) -> list[TrackResult]:
        if not self.states:
            raise RuntimeError("call init_many(frame, boxes) before update_many(frame)")
        self.states, results = self.advance(frame, self.states)
        return results

    # ---- functional API ----
    def start(self, frame: np.ndarray, boxes: Sequence[Box]) -> list[TargetState]:
        """Embed the template of each box in ``frame`` (its first frame) into a fresh state."""
        c = self.constants
        n = len(boxes)
        if n == 0:
            raise ValueError("no boxes to track")
        fill = _frame_fill(frame)
        for box in boxes:
            problem = box_problem(box, frame.shape)
            if problem:
                raise ValueError(problem)
        templates = self._scratch.get(n, c.template_size)
        searches = self._scratch.get(n, c.search_size)
        targets = []
        for i, box in enumerate(boxes):
            cx, cy, w, h = box_to_center(box)
            s_z, s_x, _ = crop_sides(w, h, c)
            crop_into(frame, (cx, cy), s_z, c.template_size, fill, templates[i])
            crop_into(frame, (cx, cy), s_x, c.search_size, fill, searches[i])
            targets.append((np.array([cx, cy], np.float64), np.array([w, h], np.float64)))
        batch = self.engine.embed(templates, searches)
        return [
            TargetState(center, size, *_row(batch, i))
            for i, (center, size) in enumerate(targets)
        ]

    def advance(
        self, frame: np.ndarray, states: Sequence[TargetState]
    ) -> tuple[list[TargetState], list[TrackResult]]:
        """One frame for every target in ``states`` (batched); returns new states and results."""
        c = self.constants
        n = len(states)
        t0 = time.perf_counter()
        fill = _frame_fill(frame)
        searches = self._scratch.get(n, c.search_size)
        scales = np.empty(n)
        widened = np.zeros(n, dtype=bool)
        # Where each search crop is cut; the selected offsets are relative to it, so a selection
        # with no offset (all head cells non-finite, say) leaves the target at the lead: it
        # coasts, its step shrinking by motion_lead each frame.
        leads = [s.center + c.motion_lead * s.velocity for s in states]
        for i, s in enumerate(states):
            s_x, scales[i], widened[i] = search_side(
                float(s.size[0]), float(s.size[1]), s.step_length, c
            )
            crop_into(frame, (leads[i][0], leads[i][1]), s_x, c.search_size, fill, searches[i])
        batch = _stack(states)
        t1 = time.perf_counter()
        corr = self.engine.correlate(searches, batch)
        t2 = time.perf_counter()
        heads = self.engine.refine(corr.corr_map, batch.history)
        t3 = time.perf_counter()

        score, boxes = decode_heads(heads.cls, heads.quality, heads.loc, c)
        frame_wh = (frame.shape[1], frame.shape[0])
        centers, sizes, confidences = [], [], np.empty(n)
        crop_centers = np.empty((n, 2))
        for i, s in enumerate(states):
            sel = select_box(score[i], boxes[i], (s.size[0], s.size[1]), scales[i], self.window, c)
            center, size = update_target(
                (leads[i][0], leads[i][1]), (s.size[0], s.size[1]), sel, scales[i], frame_wh, c
            )
            centers.append(np.array(center, np.float64))
            sizes.append(np.array(size, np.float64))
            confidences[i] = sel.confidence
            # The region of interest sits at the predicted box centre in search-crop pixels.
            crop_centers[i] = (c.search_center + sel.dx, c.search_center + sel.dy)
        # A widened crop shows the target smaller than T_0 does, so its region of interest
        # would put a descriptor of another scale into the memory: such frames never update it.
        update = (np.asarray(should_update(confidences, c.tau), dtype=bool) & self.memory_update
                  & ~widened)
        memory, previous = batch.memory, batch.previous
        if update.any():
            windows = np.zeros_like(previous)
            windows[update] = self.engine.roi(corr.feature[update], crop_centers[update])
            memory = push_memory(memory, windows.mean(axis=(2, 3)), update)
            previous = np.where(update[:, None, None, None], windows, previous)
        t4 = time.perf_counter()

        timings = {
            "crop": t1 - t0,
            "temporal_correlation": t2 - t1,
            "mutual_transformer": t3 - t2,
            "decode_update": t4 - t3,
        }
        new_batch = StateBatch(corr.backbone, batch.template, memory, previous, heads.history)
        new_states, results = [], []
        for i, s in enumerate(states):
            new_states.append(
                TargetState(centers[i], sizes[i], *_row(new_batch, i), frames=s.frames + 1,
                            velocity=centers[i] - s.center)
            )
            box = center_to_box(centers[i][0], centers[i][1], sizes[i][0], sizes[i][1])
            results.append(
                TrackResult(tuple(float(v) for v in box), float(confidences[i]),
                            bool(update[i]), dict(timings))
            )
        return new_states, results


def _frame_fill(frame: np.ndarray) -> np.ndarray:
    """The frame's per-channel mean (the crops' fill value), or ValueError for a frame the
    tracker cannot read. A NaN or infinite pixel makes the mean non-finite, so the mean the crop
    needs anyway is the finiteness check, at no cost per frame."""
    problem = frame_problem(frame)
    if problem:
        raise ValueError(problem)
    fill = channel_mean(frame)
    if frame.dtype != np.uint8 and not np.isfinite(fill).all():
        raise ValueError("frame has NaN or infinite pixels")
    return fill


def _row(batch: StateBatch, i: int) -> tuple:
    return (
        tuple(b[i] for b in batch.backbone),
        batch.template[i],
        batch.memory[i],
        batch.previous[i],
        batch.history[i],
    )


def _stack(states: Sequence[TargetState]) -> StateBatch:
    if len(states) == 1:  # a view, not a copy: the common single-target case
        s = states[0]
        return StateBatch(
            tuple(b[None] for b in s.backbone), s.template[None], s.memory[None],
            s.previous[None], s.history[None],
        )
    return StateBatch(
        tuple(np.stack([s.backbone[k] for s in states]) for k in range(len(states[0].backbone))),
        np.stack([s.template for s in states]),
        np.stack([s.memory for s in states]),
        np.stack([s.previous for s in states]),
        np.stack([s.history for s in states]),
    )
