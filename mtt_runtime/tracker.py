"""The tracking state machine: one frame through crop, the graphs, decoding and the memory rule.

Per target and frame (``Tracker.advance``): the aids act before the crop (``AidChain.
before_crop``: the background's motion, and under ``camera_zoom`` the size scaled by its zoom)
-> crop the search region around the last centre, led by ``motion_lead`` times the last step
and widened to ``search_per_step`` times that step's length when this is larger -> the
per-frame graphs, each fed its states and what the earlier graph of the frame gave it, as the
manifest wires them -> decode the heads and select a box -> the runtime's own state rule where
the manifest names one (MT-Track's tau rule: if the confidence beats tau, the region of interest
of the search feature becomes ``T_prev`` and its descriptor is pushed into the MTF memory) ->
the aids refine the box and learn from it (``AidChain.after_decode``; ``mtt_runtime.aids``).
What differs between architectures (the crop, the score, the state) comes from the manifest
and its tracking rules, never from a branch on the network's name.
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
from .aids import AidChain, AidState, active_aids
from .aids.background import ZoomFrame
from .constants import TUNABLE_CONSTANTS
from .crop import (
    box_problem,
    box_to_center,
    channel_mean,
    crop_with_rules,
    first_context,
    frame_problem,
    report_box,
    search_side,
)
from .engines.factory import make_engine
from .engines.protocol import Engine
from .engines.state_wiring import TAU_RULE, State, StateWiring
from .errors import ModelError, SettingError
from .heads import decode_heads, hanning_window, select_box, update_target
from .manifest import GRAPH_NAMES
from .memory import push_memory, should_update
from .snapshot import STATE_PREFIX, SnapshotError

__all__ = ["STAGES", "Box", "SnapshotError", "TargetState", "TrackResult", "Tracker"]

Box = tuple[float, float, float, float]
FRAME_GRAPHS = GRAPH_NAMES[1:]
STAGES = ("crop", *FRAME_GRAPHS, "decode_update")


@dataclass
class TargetState:
    """Everything one target's next frame depends on (arrays without the batch axis)."""

    center: np.ndarray  # (2,) cx, cy in frame pixels
    size: np.ndarray  # (2,) w, h in frame pixels
    tensors: dict[str, np.ndarray]  # the network's state, by the manifest's state names
    frames: int = 0  # frames tracked since init
    # (2,) the centre's displacement on the last frame, frame pixels (zero after init)
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # What the first frame fixed: its template side s_z (frame pixels; 0 where unknown), which
    # the large-target rule falls back to, and its channel mean (3,), the crops' fill under
    # ``crop_fill: first_frame_mean``.
    context: float = 0.0
    fill: np.ndarray | None = None
    # Under an aid that reads the background's motion: the last frame, downscaled in grey, that
    # the next frame's motion is measured against (one object shared by the targets of a
    # frame; None when no such aid runs).
    background: ZoomFrame | None = None
    # Each aid's state by the aid's name (``mtt_runtime.aids``); read-only, so copies share them.
    aids: dict[str, AidState] = field(default_factory=dict)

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
            tensors={k: v.copy() for k, v in self.tensors.items()},
            fill=None if self.fill is None else self.fill.copy(),
            aids=dict(self.aids),
        )

    def to_bytes(self) -> bytes:
        """A self-contained, checksummed snapshot (no pickle); ``from_bytes`` restores it."""
        arrays = {
            "center": self.center,
            "size": self.size,
            "frames": np.array(self.frames),
            "velocity": self.velocity,
            "context": np.array(float(self.context)),
            **({} if self.fill is None else {"fill": self.fill}),
            **snapshot.aid_arrays(self.background, self.aids),
        }
        arrays.update({STATE_PREFIX + k: v for k, v in self.tensors.items()})
        return snapshot.encode(arrays)

    @classmethod
    def from_bytes(cls, data: bytes) -> TargetState:
        """The state ``to_bytes`` wrote; :class:`SnapshotError` (a ValueError) for bytes that
        are damaged, truncated or not a snapshot. Whether it fits a model is checked when a
        tracker advances it."""
        z = snapshot.decode(data)
        background, aids = snapshot.aid_states(z)
        return cls(
            center=z["center"],
            size=z["size"],
            tensors={k[len(STATE_PREFIX):]: v for k, v in z.items()
                     if k.startswith(STATE_PREFIX)},
            frames=int(z["frames"]),
            velocity=z["velocity"],
            context=float(z["context"]),
            fill=z.get("fill"),
            background=background,  # type: ignore[arg-type]
            aids=aids,
        )


@dataclass(frozen=True)
class TrackResult:
    box: Box  # x, y, w, h in frame pixels (0-based)
    confidence: float  # score of the selected cell; compared against tau
    memory_updated: bool
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage, whole frame
    # Whether the tracker says the target is in view on this frame, and the score that says
    # it (higher is more likely present; the presence rule compares it with its thresholds).
    present: bool = True
    presence: float = float("nan")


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
    """A tracker on an :class:`Engine` (by default the exported graphs of a model folder).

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
        self.rules = model.rules
        self.wiring = model.wiring
        self.memory_update = memory_update
        self._tau_states = _tau_rule_states(self.wiring)
        if self._tau_states is None and "tau" in overrides:
            raise SettingError("this model has no tau rule (no memory): tau does not apply")
        self._shapes = self.wiring.per_target_shapes()
        self._dtypes = {st.name: np.dtype(st.dtype) for st in self.wiring.state}
        self.window = hanning_window(self.constants.score_size)
        self._scratch = _Scratch()
        # The aids the constants switch on, in their declared order (mtt_runtime.aids.registry).
        self.aids = AidChain(active_aids(self.constants))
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
        c, rules = self.constants, self.rules
        n = len(boxes)
        if n == 0:
            raise ValueError("no boxes to track")
        fill = _frame_fill(frame)
        if rules.crop_fill == "first_frame_mean":
            fill = np.mean(frame, axis=(0, 1))  # pysot's mean, kept for the whole track
        for box in boxes:
            problem = box_problem(box, frame.shape)
            if problem:
                raise ValueError(problem)
        templates = self._scratch.get(n, c.template_size)
        searches = self._scratch.get(n, c.search_size)
        targets = []
        for i, box in enumerate(boxes):
            cx, cy, w, h = box_to_center(box)
            s_z = first_context(w, h, c, rules)
            s_x = s_z * c.search_size / c.template_size
            crop_with_rules(frame, (cx, cy), s_z, c.template_size, fill, templates[i], rules)
            crop_with_rules(frame, (cx, cy), s_x, c.search_size, fill, searches[i], rules)
            targets.append((np.array([cx, cy], np.float64), np.array([w, h], np.float64), s_z))
        outputs = self.engine.run(GRAPH_NAMES[0], self.wiring.embed_feeds(templates, searches))
        batch = self.wiring.initial(outputs)
        background, aid_states = self.aids.start(frame, [(t[0], t[1]) for t in targets])
        return [
            TargetState(center, size, _row(batch, i), context=s_z, fill=fill.copy(),
                        background=background, aids=aid_states[i])
            for i, (center, size, s_z) in enumerate(targets)
        ]

    def advance(
        self, frame: np.ndarray, states: Sequence[TargetState]
    ) -> tuple[list[TargetState], list[TrackResult]]:
        """One frame for every target in ``states`` (batched); returns new states and results.
        ValueError for a frame the tracker cannot read or a state that does not fit the model
        (a snapshot of another model, say)."""
        c, rules, wiring = self.constants, self.rules, self.wiring
        n = len(states)
        t0 = time.perf_counter()
        for s in states:
            self._check_state(s)
        frame_fill = _frame_fill(frame)
        seen = self.aids.before_crop(frame, states)
        states = [s if v.size is s.size else replace(s, size=v.size)
                  for s, v in zip(states, seen.targets, strict=True)]
        first_fill = rules.crop_fill == "first_frame_mean"
        searches = self._scratch.get(n, c.search_size)
        scales = np.empty(n)
        widened = np.zeros(n, dtype=bool)
        # Where each search crop is cut; the selected offsets are relative to it, so a selection
        # with no offset (all head cells non-finite, say) leaves the target at the lead: it
        # coasts, its step shrinking by motion_lead each frame.
        leads = [s.center + c.motion_lead * s.velocity for s in states]
        for i, s in enumerate(states):
            s_x, scales[i], widened[i] = search_side(
                float(s.size[0]), float(s.size[1]), s.step_length, c, rules, frame.shape,
                s.context,
            )
            fill = s.fill if first_fill and s.fill is not None else frame_fill
            crop_with_rules(frame, (leads[i][0], leads[i][1]), s_x, c.search_size, fill,
                            searches[i], rules)
        batch = _stack(states)
        timings = {"crop": time.perf_counter() - t0}
        outputs: dict[str, dict[str, np.ndarray]] = {}
        for graph in FRAME_GRAPHS:
            t = time.perf_counter()
            outputs[graph] = self.engine.run(graph, wiring.feeds_for(graph, batch, outputs,
                                                                     searches))
            timings[graph] = time.perf_counter() - t
        t3 = time.perf_counter()
        new_batch = wiring.advance(batch, outputs)

        score, boxes = decode_heads(wiring.output("cls", outputs),
                                    wiring.output("quality", outputs),
                                    wiring.output("loc", outputs), c, rules)
        frame_wh = (frame.shape[1], frame.shape[0])
        centers, sizes, confidences = [], [], np.empty(n)
        crop_centers = np.empty((n, 2))
        for i, s in enumerate(states):
            sel = select_box(score[i], boxes[i], (s.size[0], s.size[1]), scales[i], self.window,
                             c, rules)
            center, size = update_target(
                (leads[i][0], leads[i][1]), (s.size[0], s.size[1]), sel, scales[i], frame_wh, c
            )
            centers.append(np.array(center, np.float64))
            sizes.append(np.array(size, np.float64))
            confidences[i] = sel.confidence
            # The region of interest sits at the predicted box centre in search-crop pixels.
            crop_centers[i] = (c.search_center + sel.dx, c.search_center + sel.dy)
        update = np.zeros(n, dtype=bool)
        if self._tau_states is not None:
            update = self._tau_rule(new_batch, outputs, confidences, crop_centers, widened)
        centers, sizes, aid_states = self.aids.after_decode(frame, states, seen, centers, sizes,
                                                            c.min_size)
        timings["decode_update"] = time.perf_counter() - t3

        new_states, results = [], []
        for i, s in enumerate(states):
            new_states.append(
                replace(s, center=centers[i], size=sizes[i], tensors=_row(new_batch, i),
                        frames=s.frames + 1, velocity=centers[i] - s.center,
                        background=seen.background, aids=aid_states[i])
            )
            box = report_box(centers[i][0], centers[i][1], sizes[i][0], sizes[i][1], rules)
            results.append(
                TrackResult(tuple(float(v) for v in box), float(confidences[i]),
                            bool(update[i]), dict(timings))
            )
        return new_states, results

    def _tau_rule(self, batch: State, outputs: dict[str, dict[str, np.ndarray]],
                  confidences: np.ndarray, crop_centers: np.ndarray,
                  widened: np.ndarray) -> np.ndarray:
        """MT-Track's memory update, in place on ``batch``; returns which targets updated.

        A widened crop shows the target smaller than T_0 does, so its region of interest
        would put a descriptor of another scale into the memory: such frames never update it.
        """
        memory_name, previous_name = self._tau_states  # type: ignore[misc]
        update = (np.asarray(should_update(confidences, self.constants.tau), dtype=bool)
                  & self.memory_update & ~widened)
        if update.any():
            feature = self.wiring.output("search_feature", outputs)
            previous = batch[previous_name]
            windows = np.zeros_like(previous)
            windows[update] = self.engine.roi(feature[update], crop_centers[update])
            batch[memory_name] = push_memory(batch[memory_name], windows.mean(axis=(2, 3)),
                                             update)
            batch[previous_name] = np.where(update[:, None, None, None], windows, previous)
        return update

    def _check_state(self, state: TargetState) -> None:
        """ValueError unless the state's tensors are this model's: names, shapes, dtypes."""
        tensors = state.tensors
        if tensors.keys() != self._shapes.keys():
            raise ValueError(
                f"target state does not fit this model: it holds {', '.join(sorted(tensors))}, "
                f"the model's state is {', '.join(sorted(self._shapes))}")
        for name, shape in self._shapes.items():
            value = tensors[name]
            if value.shape != shape or value.dtype != self._dtypes[name]:
                raise ValueError(
                    f"target state does not fit this model: {name} is {value.dtype} "
                    f"{value.shape}, the model's is {self._dtypes[name]} {shape}")


def _tau_rule_states(wiring: StateWiring) -> tuple[str, str] | None:
    """(memory, previous) state names where the manifest leaves them to the tau rule; None for
    a model without the rule; ModelError for a manifest the rule cannot work with."""
    owned = wiring.runtime_owned(TAU_RULE)
    if not owned:
        return None
    memory, previous = wiring.role("memory"), wiring.role("previous")
    if (len(memory) != 1 or len(previous) != 1 or sorted(owned) != sorted(memory + previous)
            or "search_feature" not in wiring.runtime_outputs):
        raise ModelError("manifest: the tau rule needs one memory and one previous state, "
                         "both runtime-owned, and a search_feature output")
    return memory[0], previous[0]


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


def _row(batch: State, i: int) -> dict[str, np.ndarray]:
    return {k: v[i] for k, v in batch.items()}


def _stack(states: Sequence[TargetState]) -> State:
    if len(states) == 1:  # views, not copies: the common single-target case
        return {k: v[None] for k, v in states[0].tensors.items()}
    return {k: np.stack([s.tensors[k] for s in states]) for k in states[0].tensors}
