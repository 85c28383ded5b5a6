"""Which aids exist, in the order they run, and the state type each keeps.

The order is declared once: the camera's zoom acts before the crop; after decoding the filter
places the centre, the target's flow corrects a box that strays from the target's own points,
and the colour match refines the result last (it cuts the window the flow keeps). A new aid is
one module and one line here.
"""

from __future__ import annotations

from typing import Any

from .background import ZoomFrame
from .base import Aid, AidState
from .box_refine import BoxRefine, FirstPatch
from .camera_zoom import CameraZoom
from .correlation_filter import CorrelationFilter, FilterState
from .target_flow import FlowTrack, TargetFlow

__all__ = ["BACKGROUND", "active_aids", "aid_names", "register", "state_type", "unregister"]

# The snapshot name of the background's last frame, kept beside the aids' states.
BACKGROUND = "background"

_AIDS: list[Aid] = [CameraZoom(), CorrelationFilter(), TargetFlow(), BoxRefine()]
_STATE_TYPES: dict[str, type[AidState]] = {
    BACKGROUND: ZoomFrame, "correlation_filter": FilterState, "target_flow": FlowTrack,
    "box_refine": FirstPatch,
}


def active_aids(constants: Any) -> tuple[Aid, ...]:
    """The registered aids these tracking constants switch on, in their declared order."""
    return tuple(aid for aid in _AIDS if aid.enabled(constants))


def aid_names() -> tuple[str, ...]:
    return tuple(aid.name for aid in _AIDS)


def state_type(name: str) -> type[AidState] | None:
    """The state class a snapshot's ``aid:<name>:`` arrays restore into (None: unknown)."""
    return _STATE_TYPES.get(name)


def register(aid: Aid, state: type[AidState] | None = None, before: str | None = None) -> Aid:
    """Add ``aid`` to the order (last, or just before the aid named ``before``), with the
    state class its snapshots hold; ValueError for a name already taken."""
    if aid.name in aid_names() or aid.name == BACKGROUND:
        raise ValueError(f"an aid named {aid.name!r} is already registered")
    names = aid_names()
    if before is not None and before not in names:
        raise ValueError(f"no aid named {before!r} to register before")
    _AIDS.insert(names.index(before) if before is not None else len(_AIDS), aid)
    if state is not None:
        _STATE_TYPES[aid.name] = state
    return aid


def unregister(name: str) -> None:
    """Remove the aid ``name`` (and its state class); KeyError where none is registered."""
    index = aid_names().index(name) if name in aid_names() else None
    if index is None:
        raise KeyError(name)
    del _AIDS[index]
    _STATE_TYPES.pop(name, None)
