"""Tracking constants: crop geometry, head decoding and the update rule.

The exporter writes these into ``manifest.json`` and the runtime reads them back, so every field
is a plain ``int`` or ``float`` (JSON-plain). Defaults follow ``design/model-spec.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .errors import InputError, finite_number


@dataclass(frozen=True)
class ConstantSpec:
    """What one tracking constant is: its meaning, its bounds (inclusive unless ``open_low``),
    whether a user may set it (``mtt-export --constant``), and whether a manifest may omit it
    (a field newer than manifest format 1, written only when it differs from its default, so
    a manifest that does not use it still loads in an older runtime)."""

    doc: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    tunable: bool = False
    optional: bool = False

    def check(self, name: str, value: float) -> None:
        """ValueError naming ``name`` and its bounds unless ``value`` lies within them."""
        below = self.low is not None and (value <= self.low if self.open_low else value < self.low)
        above = self.high is not None and (value >= self.high if self.open_high
                                           else value > self.high)
        if below or above:
            raise ValueError(f"{name} must {self.bounds()}, got {value:g}")

    def bounds(self) -> str:
        """The bounds in words: "lie in [0, 1]", "be non-negative", "be at least 1"."""
        if self.low is not None and self.high is not None:
            return (f"lie in {'(' if self.open_low else '['}{self.low:g}, "
                    f"{self.high:g}{')' if self.open_high else ']'}")
        if self.low is not None:
            if self.low == 0:
                return "be positive" if self.open_low else "be non-negative"
            return f"be {'greater than' if self.open_low else 'at least'} {self.low:g}"
        if self.high is not None:
            return f"be {'below' if self.open_high else 'at most'} {self.high:g}"
        return "be finite"


def _const(default: float, doc: str, **spec: Any) -> Any:
    return field(default=default, metadata={"spec": ConstantSpec(doc, **spec)})


_POSITIVE = {"low": 1}  # sizes, strides and lengths (integers)


@dataclass(frozen=True)
class TrackingConstants:
    """Every number the runtime needs between graphs; nothing else hard-codes them."""

    template_size: int = _const(127, "template crop side (pixels)", **_POSITIVE)
    search_size: int = _const(287, "search crop side (pixels); its centre pixel is 143",
                              **_POSITIVE)
    context_amount: float = _const(0.5, "s_z = sqrt((w + c(w+h)) (h + c(w+h)))", low=0)
    feature_stride: int = _const(8, "search feature cell j is centred on crop pixel "
                                    "offset + stride*j", **_POSITIVE)
    feature_offset: int = _const(43, "crop pixel of search feature cell 0", low=0)
    feature_size: int = _const(26, "search feature map side", **_POSITIVE)
    roi_size: int = _const(6, "region-of-interest window side (template feature side)",
                           **_POSITIVE)
    score_size: int = _const(11, "head map side", **_POSITIVE)
    head_stride: int = _const(16, "head cell i is centred on crop pixel "
                                  "head_offset + head_stride*i", **_POSITIVE)
    head_offset: int = _const(63, "crop pixel of head cell 0", low=0)
    loc_scale: float = _const(143.0, "(l, r, t, b) = atanh(clip(loc)) * loc_scale", low=0)
    penalty_k: float = _const(0.0595, "scale/ratio change penalty", low=0, tunable=True)
    window_influence: float = _const(0.43985, "cosine (Hanning) window weight", low=0, high=1,
                                     tunable=True)
    # A smoothing weight: above 1 it would extrapolate the size.
    lr: float = _const(0.3148, "size learning rate lr0", low=0, high=1, tunable=True)
    tau: float = _const(3.0, "template-memory update threshold (strictly greater)",
                        tunable=True)
    memory_length: int = _const(3, "MTF descriptor memory length n", **_POSITIVE)
    min_size: float = _const(10.0, "smallest target side in frame pixels", low=0, tunable=True)
    loc_clip: float = _const(0.99, "loc is clipped to [-loc_clip, loc_clip] before atanh",
                             low=0, high=1, open_low=True, open_high=True)
    # 0 is the spec's crop at the last centre; 1 expects the target to repeat its last step
    # (a damping factor: above 1 it overshoots).
    motion_lead: float = _const(0.0, "the search crop is cut at centre + motion_lead * the "
                                     "centre's last displacement", low=0, high=1, tunable=True,
                                optional=True)
    # So a small target that moves far in a frame stays inside its search region; 0 keeps the
    # spec's side, s_z * search_size / template_size, whatever the motion.
    search_per_step: float = _const(0.0, "the search side is at least this many times the "
                                         "length of the target's last step", low=0,
                                    tunable=True, optional=True)
    # A step can be longer than the last one, since the head reaches far into a widened crop:
    # without a bound, one wrong jump would widen the next crop, allow a longer jump, and so on
    # up to the frame's size. Below 1 it would shrink the crop.
    max_search_widening: float = _const(2.0, "the widened search side is at most this many "
                                             "times the spec's side", low=1, tunable=True,
                                        optional=True)
    # 0 is the spec's rule, where only the network's answer changes a size; the background's
    # zoom is measured on frames downscaled to camera_zoom.ZOOM_SIDE (a few ms a frame).
    camera_zoom: int = _const(0, "1: each target's size is scaled by the camera's zoom, "
                                 "measured frame to frame on the background", low=0, high=1,
                              tunable=True, optional=True)
    # 0 is the spec's rule, where the network's answer alone places the box; the match costs a
    # fraction of a millisecond per target (box_refine.MATCH_SIDE).
    box_refine: int = _const(0, "1: each box moves toward a strong match of the target's "
                                "first-frame patch (colour, normalised cross-correlation) near "
                                "it", low=0, high=1, tunable=True, optional=True)
    # 0 is the spec's rule; the filter's two feature extractions and their DFTs on 64x64
    # patches (correlation_filter.SIDE) cost about 1.4 to 1.8 ms a frame per target on a 2-core
    # EPYC (weights/README.md), and each target's state carries the learnt filter.
    correlation_filter: int = _const(0, "1: each box moves to the clear peak of a correlation "
                                        "filter learnt online on the target's earlier boxes",
                                     low=0, high=1, tunable=True, optional=True)
    # 0 is the spec's rule; the flow of 64 points in each box costs about a millisecond a
    # target on a 2-core EPYC, beside the background's motion (camera_zoom's measurement).
    target_flow: int = _const(0, "1: each box moves to where the points inside it that move "
                                 "unlike the background went, where the box strays from them",
                              low=0, high=1, tunable=True, optional=True)
    # 0 is the spec's tracker, which always answers; under 1 a target can be lost (presence.py)
    # and is searched for over the whole frame until found (redetect.py). The rule's defaults
    # were chosen for the demo weights on uav-lt-val and real-lt-val (weights/README.md).
    presence: int = _const(0, "1: each target is declared lost after weak frames, and searched "
                              "for over the frame until a strong candidate holds", low=0,
                           high=1, tunable=True, optional=True)
    lost_below: float = _const(0.7, "a frame is weak where the running confidence is below "
                                     "this share of the target's usual one (under presence)",
                               low=0, tunable=True, optional=True)
    lost_frames: int = _const(5, "this many weak frames in a row lose the target (under "
                                 "presence)", tunable=True, optional=True, **_POSITIVE)
    found_above: float = _const(0.5, "a search candidate at least this share of the target's "
                                     "usual confidence counts (under presence)", low=0,
                                tunable=True, optional=True)
    found_frames: int = _const(2, "this many frames in a row with a counted candidate find the "
                                  "target again (under presence)", tunable=True, optional=True,
                               **_POSITIVE)
    search_tiles: int = _const(8, "search crops per frame while a target is lost (under "
                                  "presence)", tunable=True, optional=True, **_POSITIVE)
    search_proposals: int = _const(1, "of the search crops, this many go where the aids see "
                                      "the target's first appearance best matched in the "
                                      "frame (under presence)", tunable=True, optional=True,
                                   low=0)

    def __post_init__(self) -> None:
        # Coerce to plain Python numbers so to_dict() is always JSON-serialisable, even when the
        # values came from numpy scalars; reject bools (an int subclass) and non-integral ints.
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"TrackingConstants.{f.name} must be a number, got {value!r}")
            as_float = float(value)
            if not math.isfinite(as_float):
                raise ValueError(f"TrackingConstants.{f.name} must be finite, got {value!r}")
            if f.type in ("int", int):
                if not as_float.is_integer():
                    raise ValueError(
                        f"TrackingConstants.{f.name} must be an integer, got {value!r}"
                    )
                coerced: int | float = int(as_float)
            else:
                coerced = as_float
            constant_spec(f.name).check(f.name, coerced)
            object.__setattr__(self, f.name, coerced)

    def to_dict(self) -> dict[str, int | float]:
        """Plain dict of every field, in declaration order; an optional field
        (``OPTIONAL_FIELDS``) is left out at its default, so a manifest that does not use it
        still loads in a runtime that predates it (which would track identically)."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if not (f.name in OPTIONAL_FIELDS and getattr(self, f.name) == f.default)
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrackingConstants:
        """Build from a manifest dict; missing keys take defaults, unknown keys raise ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown tracking constant(s): {', '.join(unknown)}")
        return cls(**d)

    def replace(self, **changes: Any) -> TrackingConstants:
        """Copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    @property
    def search_center(self) -> float:
        """Centre pixel of the search crop, (search_size - 1) / 2 (143 for 287)."""
        return (self.search_size - 1) / 2.0


def constant_spec(name: str) -> ConstantSpec:
    """The description of tracking constant ``name`` (KeyError if there is none)."""
    return _SPECS[name]


_SPECS: dict[str, ConstantSpec] = {
    f.name: f.metadata["spec"] for f in fields(TrackingConstants)
}
# The constants a user may set: choices of the tracker, not consequences of the network (pysot
# keeps them in per-dataset configs); crop sizes, strides, offsets and the memory length follow
# from the network.
TUNABLE_CONSTANTS: tuple[str, ...] = tuple(n for n, s in _SPECS.items() if s.tunable)
OPTIONAL_FIELDS: frozenset[str] = frozenset(n for n, s in _SPECS.items() if s.optional)


def parse_constant_options(items: Sequence[str], *, lists: bool = False
                           ) -> dict[str, tuple[tuple[str, ...], tuple[float, ...]]]:
    """``--constant NAME=VALUE`` options -> ``{name: (labels, values)}`` in the order given: one
    value per constant, or with ``lists`` a comma list of distinct values (``lr=0.05,0.08``, a
    sweep's settings), each label as the user wrote it. Every name must be a tunable constant,
    given once, and every value a finite number within the constant's bounds; one-line
    InputError otherwise."""
    out: dict[str, tuple[tuple[str, ...], tuple[float, ...]]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--constant {item!r}: expected "
                             f"{'NAME=VALUE[,VALUE...]' if lists else 'NAME=VALUE'}")
        if name not in TUNABLE_CONSTANTS:
            raise InputError(f"--constant {name}: not a tunable constant (one of "
                             f"{', '.join(TUNABLE_CONSTANTS)})")
        if name in out:
            raise InputError(f"--constant {name}: given twice" + (
                f" (list its values: {name}=V1,V2)" if lists else ""))
        if lists:
            labels = tuple(p.strip() for p in text.split(",") if p.strip())
            if not labels:
                raise InputError(f"--constant {name}: no value given")
        else:
            labels = (text.strip(),)
        values = tuple(finite_number(label, f"--constant {name}") for label in labels)
        if len(set(values)) != len(values):
            raise InputError(f"--constant {name}: a value is given twice")
        for value in values:
            try:
                constant_spec(name).check(name, value)
            except ValueError as exc:
                raise InputError(f"--constant {exc}") from None
        out[name] = (labels, values)
    return out
