"""The aids a tracker runs, over one frame of all its targets.

``AidChain.start`` gives each new target its aids' states. Each later frame, ``before_crop``
measures the background's motion once for the targets that saw the same last frame (each
target left out of the background) and lets every aid act on the size; ``after_decode`` lets
the aids that move the box refine the network's box, in the declared order, clips it to the
frame, and has every aid learn from the final box. States of aids the tracker does not run are
dropped rather than carried on unlearnt. A target the presence rule calls lost passes through
no aid (none learns the background); found again, ``resume`` sets its aids on the new box.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..heads import clip_box
from .background import ZoomFrame, background_motion, grey_uint8, zoom_frame
from .base import Aid, AidState, AidTarget, TrackedTarget

__all__ = ["AidChain", "AidFrame"]


@dataclass(frozen=True)
class AidFrame:
    """What ``before_crop`` measured on a frame: this frame's grey view (the next frame's
    background reference; None when no aid reads the motion) and each target as the aids see
    it (its size as the crop uses it)."""

    background: ZoomFrame | None
    targets: tuple[AidTarget, ...]


class AidChain:
    """The aids of one tracker, in their declared order."""

    def __init__(self, aids: Sequence[Aid]) -> None:
        self.aids = tuple(aids)
        self.uses_motion = any(aid.uses_motion for aid in self.aids)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(aid.name for aid in self.aids)

    def start(self, frame: np.ndarray, boxes: Sequence[tuple[np.ndarray, np.ndarray]]
              ) -> tuple[ZoomFrame | None, list[dict[str, AidState]]]:
        """(the frame's background reference, each box's aid states) for new targets."""
        background = zoom_frame(frame) if self.uses_motion else None
        states = []
        for center, size in boxes:
            held: dict[str, AidState] = {}
            for aid in self.aids:
                state = aid.start(frame, center, size)
                if state is not None:
                    held[aid.name] = state
            states.append(held)
        return background, states

    def before_crop(self, frame: np.ndarray, targets: Sequence[TrackedTarget]) -> AidFrame:
        """The background's motion for each target, and its size after every aid acted."""
        gray = grey_uint8(frame) if self.uses_motion else None
        current = zoom_frame(frame, gray) if gray is not None else None
        motions = _motions(targets, current) if current is not None else [None] * len(targets)
        seen = []
        for target, motion in zip(targets, motions, strict=True):
            view = AidTarget(target.center, target.size, target.velocity, motion, gray)
            for aid in self.aids:
                size = aid.before_crop(target.aids.get(aid.name), view)
                if size is not view.size:
                    view = replace(view, size=size)
            seen.append(view)
        return AidFrame(current, tuple(seen))

    def after_decode(self, frame: np.ndarray, targets: Sequence[TrackedTarget], seen: AidFrame,
                     centers: Sequence[np.ndarray], sizes: Sequence[np.ndarray], min_size: float
                     ) -> tuple[list[np.ndarray], list[np.ndarray], list[dict[str, AidState]]]:
        """(centres, sizes, aid states) after the aids refined each network box and learnt
        the result."""
        frame_wh = (frame.shape[1], frame.shape[0])
        out_centers, out_sizes, out_states = list(centers), list(sizes), []
        for i, target in enumerate(targets):
            held = target.aids
            taking_part = [aid for aid in self.aids if aid.name in held or aid.joins_late]
            center, size = centers[i], sizes[i]
            notes: dict[str, Any] = {}
            if any(aid.moves_box for aid in taking_part):
                for aid in taking_part:
                    if aid.moves_box and aid.name in held:
                        center, size, notes[aid.name] = aid.refine(
                            held[aid.name], frame, seen.targets[i], center, size)
                center, size = clip_box(center, size, frame_wh, min_size)
                out_centers[i], out_sizes[i] = np.array(center), np.array(size)
            learnt: dict[str, AidState] = {}
            for aid in taking_part:
                state = aid.learn(held.get(aid.name), frame, out_centers[i], out_sizes[i],
                                  notes.get(aid.name))
                if state is not None:
                    learnt[aid.name] = state
            out_states.append(learnt)
        return out_centers, out_sizes, out_states


    def resume(self, frame: np.ndarray, held: Mapping[str, AidState], center: np.ndarray,
               size: np.ndarray) -> dict[str, AidState]:
        """The aid states of a target found again at the box (center, size) of ``frame``."""
        out: dict[str, AidState] = {}
        for aid in self.aids:
            state = aid.resume(held.get(aid.name), frame, center, size)
            if state is not None:
                out[aid.name] = state
        return out


    def verdicts(self, frame: np.ndarray, held: Mapping[str, AidState], center: np.ndarray,
                 size: np.ndarray, candidate: bool) -> dict[str, bool | None]:
        """Each aid's verdict on the box (center, size) as the target's (``Aid.confirms``),
        by the aid's name."""
        return {aid.name: aid.confirms(held.get(aid.name), frame, center, size, candidate)
                for aid in self.aids}

    def confirms(self, frame: np.ndarray, held: Mapping[str, AidState], center: np.ndarray,
                 size: np.ndarray, candidate: bool) -> bool | None:
        """The aids' verdict on the box (center, size) as the target's: False where one
        refuses it, True where one confirms it and none refuses, None where none has an
        opinion."""
        return _combined(self.verdicts(frame, held, center, size, candidate))

    def continues(self, frame: np.ndarray, held: Mapping[str, AidState],
                  last_center: np.ndarray, last_size: np.ndarray, center: np.ndarray,
                  size: np.ndarray) -> bool:
        """Whether an aid follows the target's last box into the box (center, size) of
        ``frame`` (``Aid.continues``)."""
        return any(aid.continues(held.get(aid.name), frame, last_center, last_size, center,
                                 size) for aid in self.aids)

    def proposals(self, frame: np.ndarray, held: Mapping[str, AidState], size: np.ndarray,
                  count: int) -> list[np.ndarray]:
        """Where the aids place a lost target of ``size`` in ``frame`` (``Aid.proposals``),
        each aid's best first, in the chain's order; at most ``count``."""
        out: list[np.ndarray] = []
        for aid in self.aids:
            if len(out) >= count:
                break
            out += aid.proposals(held.get(aid.name), frame, size, count - len(out))
        return out[:count]


def _combined(verdicts: Mapping[str, bool | None]) -> bool | None:
    """False where an aid refuses, True where one confirms and none refuses, else None."""
    values = list(verdicts.values())
    if False in values:
        return False
    return True if True in values else None


def _motions(targets: Sequence[TrackedTarget], current: ZoomFrame) -> list[np.ndarray | None]:
    """Each target's background motion since the frame it last saw (None where it holds none):
    measured once per such frame, with every target that saw it left out of the background."""
    # States restored from snapshots hold equal frames in separate objects: grouped by content,
    # they are measured together (each target masked) as if they had never been saved.
    groups: list[tuple[ZoomFrame, list[int]]] = []
    for i, target in enumerate(targets):
        previous = target.background
        if previous is None:
            continue
        for seen, members in groups:
            if seen is previous or _same_frame(seen, previous):
                members.append(i)
                break
        else:
            groups.append((previous, [i]))
    motions: list[np.ndarray | None] = [None] * len(targets)
    for previous, members in groups:
        motion = background_motion(previous, current,
                                   [(targets[i].center, targets[i].size) for i in members])
        for i in members:
            motions[i] = motion
    return motions


def _same_frame(a: ZoomFrame, b: ZoomFrame) -> bool:
    return a.factor == b.factor and np.array_equal(a.gray, b.gray)
