"""Whether the target is in view: the presence rule, with hysteresis both ways.

Under ``presence: 1`` each target carries a :class:`Presence`. The network's confidence has a
level of its own for each target (a textured car scores higher than a grey blob), so the rule
reads it against the target's usual confidence: ``reference``, a slow running mean over the
frames it was held well (at least ``REFERENCE_FLOOR`` of the reference). While held, the
presence score is a fast running mean of the confidence (``SCORE_RATE`` of each frame) over
that reference; after ``lost_frames`` frames in a
row with the score below ``lost_below`` the target is lost, so one weak frame (a blur, a
partial occlusion) never drops it. While lost the tracker searches for it (``redetect``); a
candidate whose confidence is at least ``found_above`` of the reference on ``found_frames``
frames in a row, each near the last one, is the target found again. An aid that knows the
target's appearance has a say both ways (``Aid.confirms``: the correlation filter's peak): a box
it refuses is a weak frame, and a candidate it refuses never counts, so a look-alike of the
target's colour that the network scores as high is neither followed nor taken. A box an aid
follows the last box into (``Aid.continues``: the target's flow), as it followed every weak box
since the last good one (``trail``), is not weak where the network still scores it at
``VOUCHED_CONFIDENCE`` of the reference when an aid refuses it, or at ``FOLLOWED_CONFIDENCE``
when only its running score is low: the target changed its look faster than the filter learns
it, or turned from the network's view of it, and is still there. While lost the box follows the
network's answer in a crop about it, and the score reported is that answer's confidence over
the reference, so that each frame's score is the score of the box it reports. While that answer
stays strong and moves less than ``CANDIDATE_REACH`` a frame (``Presence.following``), it is the
thing the target was lost on, and a candidate near it is judged as one near where the target was
last held: a target given up under a shake or a turn is found again where it still is, while a
box that jumped to a look-alike, or lost its hold when the target went, never is.

The rule's constants are tracking constants (``constants.py``), so a model's manifest carries
them and ``mtt-export --constant`` sets them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from .aids.base import check_array_names, check_pixel_pair
from .constants import TrackingConstants

__all__ = ["FOLLOWED_CONFIDENCE", "SCORE_RATE", "VOUCHED_CONFIDENCE", "Presence", "held",
           "held_update", "lost_update", "running_score"]

# Each frame's confidence weighs this much in the running score: two or three frames decide.
SCORE_RATE = 0.5
# ... and this much in the reference, on frames held well: it follows a target's slow changes
# (light, scale) but not a few frames' trouble.
REFERENCE_RATE = 0.05
REFERENCE_FLOOR = 0.9
# A held box an aid refuses is not weak where the network scores it at this share of the
# reference or more and an aid follows the last box into it (``Aid.continues``): chosen on
# real-val and real-lt-val (weights/README.md, "Presence").
VOUCHED_CONFIDENCE = 0.8
# ... and a box weak by its running score alone, at this share: a target that turns or is
# half hidden scores 0.5 to 0.7 of its reference for a dozen frames while its points still
# follow (real-val and real-lt-val, weights/README.md, "Presence").
FOLLOWED_CONFIDENCE = 0.5
# A candidate counts as the same one as last frame's within this many of the target's sizes
# (the square root of its area): a target moves less than that in a frame.
CANDIDATE_REACH = 1.0


@dataclass(frozen=True)
class Presence:
    """One target's presence: what the rule decided and what it counts."""

    present: bool
    # The running score while held, the followed box's confidence while lost, each over the
    # reference (1 is the target's usual confidence).
    score: float
    reference: float  # the target's usual confidence (0: none measured yet)
    weak: int = 0  # frames in a row with the score below lost_below (while held)
    found: int = 0  # frames in a row with a candidate above found_above (while lost)
    # Where the target was last held (centre, size, frame pixels): while it is lost, the size
    # of its box and of its search crops, and where the grid of them starts.
    last_center: np.ndarray | None = None
    last_size: np.ndarray | None = None
    # The candidate counted last frame (while lost, found > 0).
    candidate: np.ndarray | None = None
    lost_for: int = 0  # frames since the target was lost
    sweep: int = 0  # the next tile of the frame-wide search
    # While held: whether an aid followed each weak box (refused by an aid, or under
    # ``lost_below`` by its running score) since the last good one from the box before it
    # (``Aid.continues``). A box reached across a break (a camera cut, a look-alike after the
    # target left) is never vouched for, however smoothly the frames after it follow it.
    trail: bool = True
    # While lost: whether the box has followed one thing since the loss, each frame's answer in
    # the crop about it at least ``found_above`` of the reference and within ``CANDIDATE_REACH``
    # of the box before it.
    following: bool = True

    def arrays(self) -> dict[str, np.ndarray]:
        """Its snapshot form: named arrays, those not measured left out."""
        out = {"present": np.array(self.present), "score": np.array(self.score),
               "reference": np.array(self.reference),
               "weak": np.array(self.weak), "found": np.array(self.found),
               "lost_for": np.array(self.lost_for), "sweep": np.array(self.sweep),
               "trail": np.array(self.trail), "following": np.array(self.following)}
        for name in ("last_center", "last_size", "candidate"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> Presence:
        """The presence whose ``arrays`` these are; ValueError for any that it cannot be."""
        counts, pairs = ("weak", "found", "lost_for", "sweep"), ("last_center", "last_size",
                                                                 "candidate")
        check_array_names(arrays, ("present", "score", "reference", *counts),
                          (*pairs, "trail", "following"))
        # Snapshots from before these flags: unbroken.
        trail = arrays.get("trail", np.array(True))
        following = arrays.get("following", np.array(True))
        for name, flag in (("present", arrays["present"]), ("trail", trail),
                           ("following", following)):
            if flag.shape != () or flag.dtype != np.bool_:
                raise ValueError(f"{name} {flag!r} is not a flag")
        present = arrays["present"]
        for name in ("score", "reference"):
            value = arrays[name]
            if value.shape != () or value.dtype.kind != "f" or not np.isfinite(value):
                raise ValueError(f"{name} {value!r} is not a finite number")
        if float(arrays["reference"]) < 0.0:
            raise ValueError(f"reference {arrays['reference']!r} is negative")
        for name in counts:
            value = arrays[name]
            if value.shape != () or value.dtype.kind not in "iu" or int(value) < 0:
                raise ValueError(f"{name} {value!r} is not a count")
        for name in pairs:
            if name in arrays:
                check_pixel_pair(name, arrays[name])
        if not bool(present) and ("last_center" not in arrays or "last_size" not in arrays):
            raise ValueError("a lost target without the box it was last held at")
        return cls(bool(present), float(arrays["score"]), float(arrays["reference"]),
                   *(int(arrays[k]) for k in ("weak", "found")),
                   *(arrays.get(k) for k in pairs), int(arrays["lost_for"]),
                   int(arrays["sweep"]), bool(trail), bool(following))


def held() -> Presence:
    """A target just started: present, its reference set by its first frames."""
    return Presence(True, 1.0, 0.0)


def running_score(state: Presence, confidence: float) -> tuple[float, float]:
    """(the running score, the reference) of a held target after a frame tracked with
    ``confidence``; a target's first frame sets the reference."""
    confidence = confidence if math.isfinite(confidence) else 0.0
    reference = state.reference if state.reference > 0.0 else max(confidence, 1e-6)
    return (1.0 - SCORE_RATE) * state.score + SCORE_RATE * confidence / reference, reference


def held_update(state: Presence, confidence: float, center: np.ndarray, size: np.ndarray,
                c: TrackingConstants, confirmed: bool = True, trail: bool = True,
                followed: bool = False) -> Presence:
    """The presence after a frame the target was tracked on with ``confidence``: still held,
    or lost on the ``lost_frames``-th weak frame in a row (the box it keeps is the last one
    seen before the weak frames). A frame whose box an aid refuses (``confirmed`` False) is
    weak whatever its confidence; one an aid vouches for (``followed``) is not weak by its
    running score; ``trail`` is the held target's ``Presence.trail`` after this frame."""
    confidence = confidence if math.isfinite(confidence) else 0.0
    score, reference = running_score(state, confidence)
    if (score >= c.lost_below or followed) and confirmed:
        # Only frames near the usual confidence move it: otherwise a target slowly replaced by
        # ground the network scores lower would bring the reference down to the ground's.
        learns = confidence >= REFERENCE_FLOOR * reference
        return Presence(True, score, (1.0 - REFERENCE_RATE) * reference
                        + REFERENCE_RATE * confidence if learns else reference,
                        last_center=np.asarray(center, np.float64).copy(),
                        last_size=np.asarray(size, np.float64).copy(), trail=trail)
    weak = state.weak + 1
    if weak < c.lost_frames:
        return replace(state, score=score, reference=reference, weak=weak, trail=trail)
    last_center = state.last_center if state.last_center is not None else center
    last_size = state.last_size if state.last_size is not None else size
    return Presence(False, score, reference,
                    last_center=np.asarray(last_center, np.float64).copy(),
                    last_size=np.asarray(last_size, np.float64).copy())


def lost_update(state: Presence, confidence: float, center: np.ndarray, size: np.ndarray,
                c: TrackingConstants, next_sweep: int, *, followed_confidence: float,
                followed_step: float, confirmed: bool = True) -> Presence:
    """The presence after a frame searched while lost, its best candidate the box (center,
    size) with ``confidence``: found again (present, held at the candidate) on the
    ``found_frames``-th frame in a row with a strong candidate near the last one, else still
    lost, scored by the followed box (``followed_confidence``, its box moved ``followed_step``
    pixels this frame). A candidate an aid refuses (``confirmed`` False) never counts."""
    relative = _relative(state, confidence)
    assert state.last_size is not None
    reach = CANDIDATE_REACH * math.sqrt(max(float(state.last_size[0] * state.last_size[1]),
                                            1.0))
    followed = _relative(state, followed_confidence)
    base = replace(state, score=followed, lost_for=state.lost_for + 1, sweep=next_sweep,
                   following=(state.following and followed >= c.found_above
                              and followed_step <= reach))
    if relative < c.found_above or not confirmed:
        return replace(base, found=0, candidate=None)
    continues = (state.candidate is not None
                 and math.dist(state.candidate, center) <= reach)
    found = state.found + 1 if continues else 1
    if found >= c.found_frames:
        return Presence(True, relative, state.reference,
                        last_center=np.asarray(center, np.float64).copy(),
                        last_size=np.asarray(size, np.float64).copy())
    return replace(base, found=found, candidate=np.asarray(center, np.float64).copy())


def _relative(state: Presence, confidence: float) -> float:
    """``confidence`` over the target's usual one (0 where it is not finite or none is
    measured)."""
    if not math.isfinite(confidence) or state.reference <= 0.0:
        return 0.0
    return confidence / state.reference
