"""TCTrack's tracking constants and rules, as its UAV configuration sets them.

Sources in TCTrack's repository: ``experiments/TCTrack/config.yaml`` (which ``tools/test.py``
uses for UAV123, UAV123_10fps and DTB70; ``config_l.yaml``, for the others, differs only in
PENALTY_K 0.0604, WINDOW_INFLUENCE 0.4401, LR 0.303), the defaults it does not override in
``pysot/core/config.py`` (``ANCHOR.STRIDE`` 16, ``TRACK.strict`` 0.5), and the literals of
``pysot/tracker/tctrack_tracker.py`` (cell offset 63, scale 143, clip 0.99, side floor 1, min
side 10). The yaml's ``TRACK.w3`` is 1.0 (config.py's default, 1.6, is overridden).
"""

from __future__ import annotations

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.tracking_rules import TrackingRules

from .model import FEATURE_STRIDE, SEARCH_SIZE, TEMPLATE_SIZE, TCTrack

# Constants a user may set with --constant for a TCTrack export; the others are TCTrack's
# geometry or belong to MT-Track's memory (unused by TCTrack).
TUNABLE = ("penalty_k", "window_influence", "lr", "min_size")

TCTRACK_RULES = TrackingRules(
    crop="subwindow",
    crop_fill="first_frame_mean",
    round_init_context=True,
    score_weights=(1.0, 1.0),  # TRACK.w2, TRACK.w3
    lr_clip=False,
    min_decoded_side=1.0,
    ratio_eps=1e-5,
    loc_clip="outside_unit",
    large_target_area=0.5,  # TRACK.strict
    box_origin="center_minus_half",
)


def tctrack_constants(model: TCTrack | None = None, **overrides: float) -> TrackingConstants:
    """TCTrack's constants; ``overrides`` may set only :data:`TUNABLE` ones."""
    bad = sorted(set(overrides) - set(TUNABLE))
    if bad:
        raise ValueError(f"not tunable for TCTrack: {', '.join(bad)} (one of {', '.join(TUNABLE)})")
    model = model or TCTrack()
    return TrackingConstants(
        template_size=TEMPLATE_SIZE,  # TRACK.EXEMPLAR_SIZE
        search_size=SEARCH_SIZE,  # TRACK.INSTANCE_SIZE
        context_amount=0.5,  # TRACK.CONTEXT_AMOUNT
        feature_stride=FEATURE_STRIDE,
        feature_offset=int(model.feature_offset),
        feature_size=model.feature_size,
        roi_size=model.template_feature_size,
        score_size=11,  # TRAIN.OUTPUT_SIZE
        head_stride=16,  # ANCHOR.STRIDE
        head_offset=63,
        loc_scale=143.0,  # TRAIN.SEARCH_SIZE // 2
        penalty_k=0.0595,  # TRACK.PENALTY_K
        window_influence=0.43985,  # TRACK.WINDOW_INFLUENCE
        lr=0.3148,  # TRACK.LR
        min_size=10.0,  # _bbox_clip
        loc_clip=0.99,  # dcon
    ).replace(**overrides)
