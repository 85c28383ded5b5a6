"""``tracking`` in manifest.json: how crops and head maps become boxes, beyond the constants.

The numbers of tracking live in ``constants`` (:class:`TrackingConstants`); this section says
which variant of each step the model was tuned with, so one runtime can track MT-Track and
TCTrack exactly without asking which network it runs. A manifest without the section, or with
only some keys, means today's MT-Track behaviour for every key it lacks: the defaults below.

Fields (``docs/architecture.md``, "Tracking rules", has the table):

- ``crop``: ``"affine"``, a sub-pixel square of ``s`` frame pixels warped to the crop size
  (``crop.crop_into``); or ``"subwindow"``, pysot's ``get_subwindow``: an integer window of
  ``round(s)`` pixels from ``floor(c - (round(s) + 1) / 2 + 0.5)``, outside pixels set to the fill
  truncated to uint8, then ``cv2.resize`` (bilinear, on the uint8 patch) to the crop size.
- ``crop_fill``: ``"frame_mean"`` (each frame's channel mean) or ``"first_frame_mean"`` (the
  first frame's, kept for the whole track, as pysot does).
- ``round_init_context``: the first frame's template side ``s_z`` rounded to whole pixels
  (Python ``round``, half to even) before both first crops; the search side is then
  ``s_z * search_size / template_size`` of that rounded value.
- ``score_weights``: ``(w_cls, w_quality)``; a cell's score is
  ``(w_cls * softmax(cls)[fg] + w_quality * quality) / 2`` (quality stays a raw logit).
- ``lr_clip``: whether the size rate ``penalty * score * lr`` is clipped to [0, 1] (TCTrack's
  is not: its raw quality logit can take it outside).
- ``min_decoded_side``: decoded box sides (crop pixels) are floored to this before the penalty
  and the size update (TCTrack: 1, ``np.maximum(1, w)``).
- ``ratio_eps``: pysot's 1e-5 in ``change(r) = max(r, 1 / (r + eps))`` and in
  ``r_c = change((w0 / (h0 + eps)) / (w / (h + eps)))``.
- ``loc_clip``: ``"clip"`` (``clip(loc, -c, c)``) or ``"outside_unit"`` (pysot's ``dcon``: only
  values at or beyond +-1 become +-c; values between c and 1 are kept).
- ``large_target_area``: 0 turns it off; above 0, when the target's area (last size) exceeds
  this fraction of the frame's, the search side uses the first frame's ``s_z`` instead of the
  current one (TCTrack's ``cfg.TRACK.strict``, 0.5).
- ``box_origin``: how the reported box's corner follows from its centre:
  ``"inverse_of_init"`` is ``(cx - (w - 1) / 2, cy - (h - 1) / 2)`` (the spec's: a tracker that
  stands still reports its init box), ``"center_minus_half"`` is ``(cx - w / 2, cy - h / 2)``
  (pysot's report, half a pixel up and left of its own init).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

SECTION = "tracking"
CROPS = ("affine", "subwindow")
CROP_FILLS = ("frame_mean", "first_frame_mean")
LOC_CLIPS = ("clip", "outside_unit")
BOX_ORIGINS = ("inverse_of_init", "center_minus_half")


@dataclass(frozen=True)
class TrackingRules:
    """Which variant of each tracking step a model uses; the defaults are MT-Track's."""

    crop: str = "affine"
    crop_fill: str = "frame_mean"
    round_init_context: bool = False
    score_weights: tuple[float, float] = (1.0, 1.0)
    lr_clip: bool = True
    min_decoded_side: float = 1e-3  # heads.SIZE_EPS
    ratio_eps: float = 0.0
    loc_clip: str = "clip"
    large_target_area: float = 0.0
    box_origin: str = "inverse_of_init"

    def __post_init__(self) -> None:
        for name, allowed in (("crop", CROPS), ("crop_fill", CROP_FILLS),
                              ("loc_clip", LOC_CLIPS), ("box_origin", BOX_ORIGINS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"tracking.{name} must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("round_init_context", "lr_clip"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"tracking.{name} must be true or false")
        weights = tuple(self.score_weights)
        if len(weights) != 2 or not all(_finite(w) for w in weights):
            raise ValueError(f"tracking.score_weights must be two finite numbers, got {weights}")
        object.__setattr__(self, "score_weights", tuple(float(w) for w in weights))
        for name in ("min_decoded_side", "ratio_eps", "large_target_area"):
            value = getattr(self, name)
            if not _finite(value) or value < 0.0:
                raise ValueError(f"tracking.{name} must be a non-negative number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.min_decoded_side <= 0.0:  # a zero side would make the penalty's ratios inf
            raise ValueError("tracking.min_decoded_side must be positive")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["score_weights"] = list(self.score_weights)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrackingRules:
        """Missing keys take MT-Track's defaults; unknown keys raise ValueError."""
        if not isinstance(d, dict):
            raise ValueError(f"manifest {SECTION} must be an object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown {SECTION} rule(s): {', '.join(unknown)}")
        return cls(**d)


def rules_of(extra: dict[str, Any]) -> TrackingRules:
    """The rules of a manifest, from its top-level keys beyond format 1's (``Manifest.extra``)."""
    return TrackingRules.from_dict(extra.get(SECTION, {}))


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


MTT_RULES = TrackingRules()  # MT-Track's, and what a manifest without the section means
