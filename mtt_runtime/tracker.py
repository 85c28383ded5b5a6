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
from .manifest import GRAPH_NAMES, graphs_digest
from .memory import push_memory, should_update
from .presence import (
    FOLLOWED_CONFIDENCE,
    VOUCHED_CONFIDENCE,
    Presence,
    held,
    held_update,
    lost_update,
    running_score,
)
from .redetect import search_centres, tile_grid
from .snapshot import STATE_PREFIX, SnapshotError

__all__ = ["STAGES", "Box", "SnapshotError", "TargetState", "TrackResult", "Tracker"]

Box = tuple[float, float, float, float]
FRAME_GRAPHS = GRAPH_NAMES[1:]
# A lost target's strong search candidates the aids are asked about, most confident first.
CANDIDATES_ASKED = 3
# A candidate within this many of the target's sizes of where it was last held is near it.
NEAR_LAST_HELD = 2.0
# A candidate no aid has an opinion on (every aid off, or a filter that does not know the
# target) counts only at this share of the target's usual confidence, not at found_above; near
# where the target was last held, at the share that keeps a held target (lost_below).
UNCONFIRMED_FOUND = 0.9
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
    # Under ``presence``: whether the target is held or lost, and what the rule counts.
    presence: Presence | None = None
    # The model the state belongs to (a digest of its graphs' hashes; "" where unknown): a
    # state, and so a snapshot, tracks only with the model that made it.
    model: str = ""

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
            **snapshot.aid_arrays(self.background, self.aids, self.presence),
            **({"model": np.array(self.model)} if self.model else {}),
        }
        arrays.update({STATE_PREFIX + k: v for k, v in self.tensors.items()})
        return snapshot.encode(arrays)

    @classmethod
    def from_bytes(cls, data: bytes) -> TargetState:
        """The state ``to_bytes`` wrote; :class:`SnapshotError` (a ValueError) for bytes that
        are damaged, truncated or not a snapshot. Whether it fits a model is checked when a
        tracker advances it."""
        z, background, aids, presence = snapshot.decode_state(data)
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
            presence=presence,
            model=str(z["model"]) if "model" in z else "",
        )


@dataclass(frozen=True)
class TrackResult:
    box: Box  # x, y, w, h in frame pixels (0-based)
    confidence: float  # score of the selected cell; compared against tau
    memory_updated: bool
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage, whole frame
    # Whether the tracker says the target is in view on this frame (always, without the
    # presence rule), and the score that says it: the rule's running score, the confidence of
    # the box it reports while lost, the confidence without the rule. While lost, ``box`` is
    # where the search follows the target (``Tracker._search_crops``).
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
        ``precision`` (fp32 | bf16 | int8 | auto) and ``threads`` pick the engine of a model
        folder (``make_engine``); both raise ValueError when out of range. ``auto`` runs the
        fastest variant this CPU runs natively and the folder holds (measured once, cached;
        ``precision_choice(tracker.engine)`` says which and why); the default stays fp32, so
        that the library's boxes are the same on every machine. ``constants`` overrides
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
        self.model_id = model_id(model)
        self._shapes = self.wiring.per_target_shapes()
        self._dtypes = {st.name: np.dtype(st.dtype) for st in self.wiring.state}
        self.window = hanning_window(self.constants.score_size)
        # A lost target's search crops are read with no window (its weight 0).
        self._search_constants = self.constants.replace(window_influence=0.0)
        self._scratch = _Scratch()
        # The aids the constants switch on, in their declared order (mtt_runtime.aids.registry).
        self.aids = AidChain(active_aids(self.constants))
        self.states: list[TargetState] = []

    # ---- stateful convenience API (one caller at a time) ----
    def init(self, frame: np.ndarray, box: Box) -> None:
        self.states = self.start(frame, [box])

    def update(self, frame: np.ndarray) -> TrackResult:
        if len(self.states) > 1:
            raise RuntimeError(f"this tracker holds {len(self.states)} targets (init_many): "
                               "use update_many(frame)")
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
                        background=background, aids=aid_states[i],
                        presence=held() if c.presence else None, model=self.model_id)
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
        if n == 0:  # an app that dropped every target
            return [], []
        t0 = time.perf_counter()
        for s in states:
            self._check_state(s)
        frame_fill = _frame_fill(frame)
        frame_wh = (frame.shape[1], frame.shape[0])
        lost = [bool(c.presence) and s.presence is not None and not s.presence.present
                for s in states]
        held_ids = [i for i in range(n) if not lost[i]]
        seen = self.aids.before_crop(frame, [states[i] for i in held_ids])
        states = list(states)
        for i, view in zip(held_ids, seen.targets, strict=True):
            if view.size is not states[i].size:
                states[i] = replace(states[i], size=view.size)
        crops = [crop for i, s in enumerate(states)
                 for crop in (self._search_crops(i, s, frame) if lost[i]
                              else [self._tracking_crop(i, s, frame.shape)])]
        first_fill = rules.crop_fill == "first_frame_mean"
        searches = self._scratch.get(len(crops), c.search_size)
        for row, crop in enumerate(crops):
            s = states[crop.target]
            fill = s.fill if first_fill and s.fill is not None else frame_fill
            crop_with_rules(frame, (crop.center[0], crop.center[1]), crop.side, c.search_size,
                            fill, searches[row], rules)
        batch = _stack(states, [crop.target for crop in crops])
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
        centers, sizes = [], []
        confidences = np.empty(len(crops))
        crop_centers = np.empty((len(crops), 2))
        flat = [_is_flat(searches[row]) for row in range(len(crops))]
        for row, crop in enumerate(crops):
            s = states[crop.target]
            # A search crop has no prior on where in it the target lies: no window.
            consts = self._search_constants if crop.search else c
            sel = select_box(score[row], boxes[row], (crop.size[0], crop.size[1]), crop.scale,
                             self.window, consts, rules)
            center, size = update_target((crop.center[0], crop.center[1]),
                                         (crop.size[0], crop.size[1]), sel, crop.scale,
                                         frame_wh, consts)
            confidence = sel.confidence
            if flat[row]:
                # A crop with nothing in it (a black, white or grey frame) shows no target: the
                # box stays where it was, and the frame counts as one without the target.
                center, size, confidence = (s.center[0], s.center[1]), crop.size, 0.0
            centers.append(np.array(center, np.float64))
            sizes.append(np.array(size, np.float64))
            confidences[row] = confidence
            # The region of interest sits at the predicted box centre in search-crop pixels.
            crop_centers[row] = (c.search_center + sel.dx, c.search_center + sel.dy)
        tracked_rows = np.array([not crop.search for crop in crops])
        update = np.zeros(len(crops), dtype=bool)
        if self._tau_states is not None:
            # A searched crop never teaches the memory: it is not yet known to hold the target.
            update = self._tau_rule(new_batch, outputs, np.where(tracked_rows, confidences,
                                                                 -np.inf),
                                    crop_centers, np.array([crop.widened for crop in crops]))
        row_of = {crop.target: row for row, crop in enumerate(crops) if not crop.search}
        held_rows = [row_of[i] for i in held_ids]
        refined = self.aids.after_decode(frame, [states[i] for i in held_ids], seen,
                                         [centers[r] for r in held_rows],
                                         [sizes[r] for r in held_rows], c.min_size)
        new_states: list[TargetState] = list(states)
        for k, i in enumerate(held_ids):
            new_states[i] = self._tracked(states[i], frame, refined[0][k], refined[1][k],
                                          _row(new_batch, held_rows[k]), refined[2][k],
                                          seen.background, float(confidences[held_rows[k]]))
        for i in (i for i in range(n) if lost[i]):
            rows = [r for r, crop in enumerate(crops) if crop.target == i]
            best, confirmed = self._best_candidate(states[i], frame, rows, confidences,
                                                   centers, sizes)
            new_states[i] = self._searched(states[i], frame, centers[best], sizes[best],
                                           float(confidences[best]), crops[rows[0]].sweep,
                                           seen.background, confirmed, centers[rows[0]],
                                           float(confidences[rows[0]]))
        results = []
        timings["decode_update"] = time.perf_counter() - t3
        for i, st in enumerate(new_states):
            row = row_of.get(i)
            confidence = (float(confidences[row]) if row is not None else st.presence.score)
            results.append(self._result(st, confidence, row is not None and bool(update[row]),
                                        timings))
        return new_states, results

    def _tracking_crop(self, target: int, s: TargetState, frame_shape: tuple[int, ...]
                       ) -> SearchCrop:
        """The crop of a held target: at its centre led by ``motion_lead`` times its last step,
        widened for a long step (``crop.search_side``)."""
        c = self.constants
        side, scale, widened = search_side(float(s.size[0]), float(s.size[1]), s.step_length, c,
                                           self.rules, frame_shape, s.context)
        # Where the crop is cut; the selected offsets are relative to it, so a selection with
        # no offset (all head cells non-finite, say) leaves the target at the lead: it coasts,
        # its step shrinking by motion_lead each frame.
        return SearchCrop(target, s.center + c.motion_lead * s.velocity, side, scale, widened,
                          s.size)

    def _search_crops(self, target: int, s: TargetState, frame: np.ndarray
                      ) -> list[SearchCrop]:
        """The crops a lost target is searched in on this frame (``redetect``)."""
        p = s.presence
        assert p is not None and p.last_center is not None and p.last_size is not None
        side, scale, _ = search_side(float(p.last_size[0]), float(p.last_size[1]), 0.0,
                                     self.constants, self.rules, None, s.context)
        c = self.constants
        grid = tile_grid(frame.shape[1::-1], side, c, p.last_center)
        first = p.candidate if p.candidate is not None else p.last_center
        count = min(c.search_proposals, c.search_tiles - 1)
        proposed = self.aids.proposals(frame, s.aids, p.last_size, count) if count > 0 else []
        # The first crop follows the lost target's box (``_searched``): a target the rule gave
        # up while it stayed in view (a shake, a turn) is still boxed, and searched, there.
        follow = [] if np.array_equal(s.center, first) else [s.center]
        centres, sweep = search_centres(grid, [*follow, first, *proposed], c.search_tiles,
                                        p.sweep)
        return [SearchCrop(target, centre, side, scale, False, p.last_size, True, sweep)
                for centre in centres]

    def _tracked(self, s: TargetState, frame: np.ndarray, center: np.ndarray,
                 size: np.ndarray, tensors: dict[str, np.ndarray], aids: dict[str, AidState],
                 background: ZoomFrame | None, confidence: float) -> TargetState:
        """A held target's next state; under ``presence``, lost where this frame makes it so
        (its box then this frame's at the size it was last held, its network state as it
        is)."""
        presence = None
        if self.constants.presence:
            start = s.presence if s.presence is not None else held()
            # Judged by what the aids knew before this frame taught them.
            verdicts = self.aids.verdicts(frame, s.aids, center, size, candidate=False)
            refused = [name for name, verdict in verdicts.items() if verdict is False]
            confirmed, trail, followed = True, True, False
            if refused or running_score(start, confidence)[0] < self.constants.lost_below:
                bar = VOUCHED_CONFIDENCE if refused else FOLLOWED_CONFIDENCE
                followed, trail = self._vouched(s, start, frame, center, size, confidence, bar)
                confirmed = followed or not refused
            if not confirmed:
                # An aid does not learn a box it refuses that nothing vouches for: learnt, an
                # occluder sliding over the target or the ground it left becomes the look the
                # aid confirms.
                aids = {**aids, **{name: s.aids[name] for name in refused if name in s.aids}}
            presence = held_update(start, confidence, center, size, self.constants, confirmed,
                                   trail, followed)
            if not presence.present:
                assert presence.last_size is not None
                size = presence.last_size.copy()
        return replace(s, center=center, size=size, tensors=tensors, frames=s.frames + 1,
                       velocity=(center - s.center if presence is None or presence.present
                                 else np.zeros(2)),
                       background=background, aids=aids, presence=presence)

    def _vouched(self, s: TargetState, presence: Presence, frame: np.ndarray,
                 center: np.ndarray, size: np.ndarray, confidence: float, bar: float
                 ) -> tuple[bool, bool]:
        """(whether a weak held box is still the target, the trail after it): it is where an
        aid follows the last box into it (``Aid.continues``) and has done so for every weak box
        since the last good one (``Presence.trail``), and the network scores it at ``bar`` of
        the target's usual confidence or more: the target changed its look and did not go."""
        if presence.reference <= 0.0:
            return False, presence.trail
        trail = presence.trail and self.aids.continues(frame, s.aids, s.center, s.size, center,
                                                       size)
        return trail and confidence >= bar * presence.reference, trail

    def _best_candidate(self, s: TargetState, frame: np.ndarray, rows: list[int],
                        confidences: np.ndarray, centers: list[np.ndarray],
                        sizes: list[np.ndarray]) -> tuple[int, bool]:
        """(row, confirmed) of a lost target's best candidate: the most confident one that
        is strong enough and an aid confirms (or, where none has an opinion, that is as
        confident as ``UNCONFIRMED_FOUND``, or ``lost_below`` near where it was last held),
        asked of at most ``CANDIDATES_ASKED`` in order of confidence; else the most confident
        one, unconfirmed."""
        ranked = sorted(rows, key=lambda r: -confidences[r])
        p = s.presence
        assert p is not None
        strong = [r for r in ranked if p.reference > 0.0
                  and confidences[r] / p.reference >= self.constants.found_above]
        assert p.last_center is not None and p.last_size is not None
        reach = NEAR_LAST_HELD * float(np.sqrt(max(p.last_size[0] * p.last_size[1], 1.0)))
        for row in strong[:CANDIDATES_ASKED]:
            # Near where it was last held, or near the box that has followed it since
            # (``Presence.following``), the target is more likely than any look-alike: the aids
            # judge such a candidate as they judge a held box.
            near = (float(np.hypot(*(centers[row] - p.last_center))) <= reach
                    or (p.following and float(np.hypot(*(centers[row] - s.center))) <= reach))
            verdict = self.aids.confirms(frame, s.aids, centers[row], sizes[row],
                                         candidate=not near)
            # On the network's word alone, only a candidate as confident as the target held;
            # near where it was held, one that would have kept it held.
            bar = self.constants.lost_below if near else UNCONFIRMED_FOUND
            if verdict or (verdict is None and confidences[row] / p.reference >= bar):
                return row, True
        return ranked[0], not strong

    def _searched(self, s: TargetState, frame: np.ndarray, center: np.ndarray,
                  size: np.ndarray, confidence: float, sweep: int,
                  background: ZoomFrame | None, confirmed: bool, followed: np.ndarray,
                  followed_confidence: float) -> TargetState:
        """A lost target's next state after its best candidate (center, size, confidence):
        found again, it resumes there with the network state it was lost with; else it stays
        lost, nothing of it learnt, its box moved to ``followed`` (the answer in the crop about
        its box, scored ``followed_confidence``)."""
        assert s.presence is not None
        presence = lost_update(s.presence, confidence, center, size, self.constants, sweep,
                               followed_confidence=followed_confidence,
                               followed_step=float(np.hypot(*(followed - s.center))),
                               confirmed=confirmed)
        if not presence.present:
            return replace(s, center=followed.copy(), frames=s.frames + 1, background=background,
                           presence=presence)
        return replace(s, center=center.copy(), size=size.copy(), frames=s.frames + 1,
                       velocity=np.zeros(2), background=background,
                       aids=self.aids.resume(frame, s.aids, center, size), presence=presence)

    def _result(self, s: TargetState, confidence: float, memory_updated: bool,
                timings: dict[str, float]) -> TrackResult:
        box = report_box(s.center[0], s.center[1], s.size[0], s.size[1], self.rules)
        p = s.presence
        return TrackResult(tuple(float(v) for v in box), confidence, memory_updated,
                           dict(timings), present=p is None or p.present,
                           presence=confidence if p is None else p.score)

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
        """ValueError unless the state is this model's: made by it (where both are known),
        and its tensors' names, shapes, dtypes."""
        if state.model and self.model_id and state.model != self.model_id:
            raise ValueError(f"target state belongs to another model (its graphs' digest is "
                             f"{state.model}, this tracker's model's is {self.model_id}): a "
                             "state tracks only with the model that made it")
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


def model_id(engine: Engine) -> str:
    """A digest of the engine's graphs, as its manifest hashes them ("" for an engine without
    a manifest, such as the PyTorch reference's)."""
    manifest = getattr(engine, "manifest", None)
    return "" if manifest is None else graphs_digest(manifest)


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
    if frame.dtype != np.uint8:
        if not np.isfinite(fill).all():
            raise ValueError("frame has NaN or infinite pixels")
        # A frame scaled to 0..1 (a common convention elsewhere) reads as a black frame here
        # and tracks garbage; a real 0..255 frame that dark has nothing to track either.
        brightest = float(frame.max())
        if 0.0 < brightest <= 1.0:
            raise ValueError(f"frame is {frame.dtype} with values in 0..{brightest:.3g}: the "
                             "tracker reads 0..255 (multiply by 255, or pass uint8)")
    return fill


# A crop whose pixels vary less than this (standard deviation, 0..255) is featureless.
FLAT_CROP_STD = 0.5


def _is_flat(crop: np.ndarray) -> bool:
    """Whether a (3, S, S) search crop is featureless; read on every fourth pixel, which any
    texture the network could follow still shows."""
    return float(crop[:, ::4, ::4].std()) < FLAT_CROP_STD


def _row(batch: State, i: int) -> dict[str, np.ndarray]:
    return {k: v[i] for k, v in batch.items()}


def _stack(states: Sequence[TargetState], rows: Sequence[int]) -> State:
    """The batch of ``rows``' targets' tensors (a target searched in several crops repeats)."""
    if len(rows) == 1:  # views, not copies: the common single-target case
        return {k: v[None] for k, v in states[rows[0]].tensors.items()}
    return {k: np.stack([states[i].tensors[k] for i in rows]) for k in states[0].tensors}


@dataclass(frozen=True)
class SearchCrop:
    """One row of a frame's batch: which target, where its crop is cut (centre and side in
    frame pixels, the scale to crop pixels), whether it is widened, the size it is read
    with, and for a lost target's search the next sweep position."""

    target: int
    center: np.ndarray
    side: float
    scale: float
    widened: bool
    size: np.ndarray
    search: bool = False
    sweep: int = 0
