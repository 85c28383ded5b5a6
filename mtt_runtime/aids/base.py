"""The interface every aid implements, and the state it keeps.

An aid is a classical method beside the network, switched on by the tracking constant it is
named after. Per target it may start on the first frame's box (``start``), act on the size
before the crop (``before_crop``, as the camera's zoom does), refine the network's box after
decoding (``refine``) and learn from the final box (``learn``). What several aids read, the
background's motion since the target's last frame, is measured once per frame by the chain
(``chain.AidChain``) and handed to them in :class:`AidTarget`.

An aid's state is a frozen dataclass of named arrays (:class:`AidState`): read-only, so copies
of a target state share it, and stored in snapshots under ``aid:<name>:<array>`` with no code
of the snapshot's own.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

__all__ = ["MAX_PIXELS", "Aid", "AidState", "AidTarget", "TrackedTarget", "check_array_names",
           "check_pixel_pair"]

# Centre, size and step in frame pixels: far beyond any frame, a number is damage, not a state.
MAX_PIXELS = 1e7


class AidState:
    """Base of an aid's state: a frozen dataclass whose fields are arrays (None: not measured).

    ``arrays`` and ``from_arrays`` are its snapshot form; ``check`` raises ValueError for
    values no aid could have made (a snapshot may come from anywhere)."""

    def arrays(self) -> dict[str, np.ndarray]:
        """The state's arrays by field name, those that are None left out."""
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = np.asarray(value)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> AidState:
        """The state whose ``arrays`` these are; ValueError for missing, unknown or impossible
        arrays."""
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        required = [n for n, f in fields.items()
                    if f.default is dataclasses.MISSING
                    and f.default_factory is dataclasses.MISSING]
        check_array_names(arrays, required, [n for n in fields if n not in required])
        state = cls(**arrays)
        state.check()
        return state

    def check(self) -> None:
        """ValueError naming the first array that no aid could have made."""


@dataclass(frozen=True)
class AidTarget:
    """One target as the aids see it on a frame: where it was on its last frame (its size
    already scaled by any aid that acted before the crop), the background's motion since
    then (a 2x3 similarity, frame pixels; None where unmeasured) and the frame in grey (uint8,
    full resolution; converted once for every aid that reads the motion, else None)."""

    center: np.ndarray
    size: np.ndarray
    velocity: np.ndarray
    motion: np.ndarray | None
    gray: np.ndarray | None = None


class TrackedTarget(Protocol):
    """What the chain reads of a tracker's target state (``tracker.TargetState``)."""

    center: np.ndarray
    size: np.ndarray
    velocity: np.ndarray
    background: Any
    aids: Mapping[str, AidState]


class Aid(ABC):
    """One aid. ``name`` is its tracking constant; the class flags tell the chain what it does:
    ``uses_motion`` (it reads the background's motion), ``moves_box`` (its ``refine`` may move
    the box, which is then clipped to the frame) and ``joins_late`` (a target without its state,
    from a tracker that ran without it, gets one from the next final box)."""

    name: ClassVar[str]
    uses_motion: ClassVar[bool] = False
    moves_box: ClassVar[bool] = True
    joins_late: ClassVar[bool] = True

    def enabled(self, constants: Any) -> bool:
        """Whether a tracker with these tracking constants runs the aid."""
        return bool(getattr(constants, self.name, 0))

    @abstractmethod
    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> AidState | None:
        """The state for a target first seen at the box (center, size) of ``frame``."""

    def before_crop(self, state: AidState | None, target: AidTarget) -> np.ndarray:
        """The target's size for this frame's crop (by default the size it had)."""
        return target.size

    def refine(self, state: AidState, frame: np.ndarray, target: AidTarget, center: np.ndarray,
               size: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """(centre, size, a note for ``learn``) after this aid looked at the box (by default
        unchanged). Called only for a target that holds the aid's state."""
        return center, size, None

    def learn(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
              size: np.ndarray, note: Any) -> AidState | None:
        """The state the next frame starts from, after the frame's final box (center, size);
        ``state`` is None for a target without one (see ``joins_late``)."""
        return state


    def resume(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
               size: np.ndarray) -> AidState | None:
        """The state after the target, lost a while, was found again at the box (center,
        size): by default it learns that box (a target without the state gets one where the
        aid ``joins_late``)."""
        if state is None and not self.joins_late:
            return None
        return self.learn(state, frame, center, size, None)


    def confirms(self, state: AidState | None, frame: np.ndarray, center: np.ndarray,
                 size: np.ndarray, candidate: bool) -> bool | None:
        """Whether the box (center, size) of ``frame`` shows the target as this aid knows it
        (None: no opinion, by default): a held target's box (``candidate`` False), which the
        target's own changes of appearance may weaken, or a lost target's search candidate,
        which must be the target beyond doubt. The presence rule drops a held target whose box
        an aid refuses and finds a lost one only at a candidate no aid refuses: the network
        alone takes a look-alike of the same colour for the target."""
        return None

    def continues(self, state: AidState | None, frame: np.ndarray, last_center: np.ndarray,
                  last_size: np.ndarray, center: np.ndarray, size: np.ndarray) -> bool | None:
        """Whether the box (center, size) of ``frame`` holds what the target's box (last_center,
        last_size) held on its last frame, followed from one frame to the next (None: no
        opinion, by default). A target that changes its look stays continuous where an aid that
        knows its look refuses it; a target that has gone leaves no such trail."""
        return None

    def proposals(self, state: AidState | None, frame: np.ndarray, size: np.ndarray,
                  count: int) -> list[np.ndarray]:
        """At most ``count`` centres in ``frame`` where a lost target of ``size`` most likely
        is, best first (none by default): the search for it crops there first."""
        return []


def check_array_names(arrays: Mapping[str, np.ndarray], required: Sequence[str],
                      optional: Sequence[str] = ()) -> None:
    """ValueError naming what is missing and what is unexpected unless ``arrays`` holds every
    ``required`` name and nothing beyond them and ``optional``."""
    unknown = sorted(set(arrays) - set(required) - set(optional))
    missing = [n for n in required if n not in arrays]
    if unknown or missing:
        raise ValueError(f"missing {missing or 'nothing'}, unexpected {unknown or 'nothing'}")


def check_pixel_pair(name: str, value: np.ndarray) -> None:
    """ValueError unless ``value`` is two finite floats within ``MAX_PIXELS``."""
    if value.dtype.kind != "f" or not np.isfinite(value).all():
        raise ValueError(f"{name} is not finite floating point")
    if value.shape != (2,) or np.abs(value).max() > MAX_PIXELS:
        raise ValueError(f"{name} {value!r} is not a pixel pair")
