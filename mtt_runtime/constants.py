"""Tracking constants: crop geometry, head decoding and the update rule.

The exporter writes these into ``manifest.json`` and the runtime reads them back, so every field
is a plain ``int`` or ``float`` (JSON-plain). Defaults follow ``design/model-spec.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

# Fields newer than manifest format 1: written only when they differ from their default.
OPTIONAL_FIELDS = frozenset({"motion_lead", "search_per_step", "max_search_widening"})


@dataclass(frozen=True)
class TrackingConstants:
    """Every number the runtime needs between graphs; nothing else hard-codes them."""

    template_size: int = 127  # template crop side (pixels)
    search_size: int = 287  # search crop side (pixels); its centre pixel is (287-1)/2 = 143
    context_amount: float = 0.5  # s_z = sqrt((w + c(w+h)) (h + c(w+h)))
    feature_stride: int = 8  # search feature cell j is centred on crop pixel offset + stride*j
    feature_offset: int = 43
    feature_size: int = 26  # search feature map side
    roi_size: int = 6  # region-of-interest window side (template feature side)
    score_size: int = 11  # head map side
    head_stride: int = 16  # head cell i is centred on crop pixel head_offset + head_stride*i
    head_offset: int = 63
    loc_scale: float = 143.0  # (l, r, t, b) = atanh(clip(loc)) * loc_scale
    penalty_k: float = 0.0595  # scale/ratio change penalty
    window_influence: float = 0.43985  # cosine (Hanning) window weight
    lr: float = 0.3148  # size learning rate lr0
    tau: float = 3.0  # template-memory update threshold (strictly greater)
    memory_length: int = 3  # MTF descriptor memory length n
    min_size: float = 10.0  # smallest target side in frame pixels
    loc_clip: float = 0.99  # loc is clipped to [-loc_clip, loc_clip] before atanh
    # The search crop is cut at centre + motion_lead * (the centre's last displacement): 0 is
    # the spec's crop at the last centre; 1 expects the target to repeat its last step.
    motion_lead: float = 0.0
    # The search side in frame pixels is at least search_per_step times the length of the
    # target's last step, so a small target that moves far in a frame stays inside its search
    # region; 0 is the spec's side, s_z * search_size / template_size, whatever the motion.
    search_per_step: float = 0.0
    # ... and at most max_search_widening times the spec's side. A step can be longer than the
    # last one, since the head reaches far into a widened crop: without a bound, one wrong jump
    # would widen the next crop, allow a longer jump, and so on up to the frame's size.
    max_search_widening: float = 2.0

    def __post_init__(self) -> None:
        # Coerce to plain Python numbers so to_dict() is always JSON-serialisable, even when the
        # values came from numpy scalars; reject bools (an int subclass) and non-integral ints.
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"TrackingConstants.{f.name} must be a number, got {value!r}")
            if f.type in ("int", int):
                as_float = float(value)
                if not as_float.is_integer():
                    raise ValueError(
                        f"TrackingConstants.{f.name} must be an integer, got {value!r}"
                    )
                coerced: int | float = int(as_float)
                # Offsets may be 0; sizes, strides and lengths must be positive.
                if coerced < 0 or (coerced == 0 and not f.name.endswith("_offset")):
                    raise ValueError(f"TrackingConstants.{f.name} must be positive, got {value!r}")
            else:
                coerced = float(value)
                if not math.isfinite(coerced):
                    raise ValueError(f"TrackingConstants.{f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, coerced)
        if not 0.0 < self.loc_clip < 1.0:
            raise ValueError(f"loc_clip must lie in (0, 1), got {self.loc_clip}")
        if not 0.0 <= self.window_influence <= 1.0:
            raise ValueError(f"window_influence must lie in [0, 1], got {self.window_influence}")
        for name in ("context_amount", "loc_scale", "lr", "min_size", "penalty_k",
                     "search_per_step"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        if self.lr > 1.0:  # a smoothing weight: above 1 it would extrapolate the size
            raise ValueError(f"lr must lie in [0, 1], got {self.lr}")
        if not 0.0 <= self.motion_lead <= 1.0:  # a damping factor: above 1 it overshoots
            raise ValueError(f"motion_lead must lie in [0, 1], got {self.motion_lead}")
        if self.max_search_widening < 1.0:  # a bound on widening: below 1 it would shrink
            raise ValueError(
                f"max_search_widening must be at least 1, got {self.max_search_widening}"
            )

    def to_dict(self) -> dict[str, int | float]:
        """Plain dict of every field, in declaration order; a field added after format 1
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
