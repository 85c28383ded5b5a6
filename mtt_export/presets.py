"""Named sets of tracking constants for ``mtt-export --preset NAME``.

A preset is the tracker's settings for a checkpoint, written once: ``make demo`` and ``make
eval`` export the demo weights with ``--preset demo``, and the documentation names the preset
instead of listing its values. ``--constant NAME=VALUE`` flags given beside a preset override its
values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType


@dataclass(frozen=True)
class Preset:
    """Tracking constants for the checkpoints of one network (``architecture``: ``mtt`` or
    ``tctrack``, as ``mtt-export --arch`` names them)."""

    summary: str
    constants: Mapping[str, float] = field(default_factory=dict)
    architecture: str = "mtt"

    def __post_init__(self) -> None:
        object.__setattr__(self, "constants", MappingProxyType(dict(self.constants)))


PRESETS: Mapping[str, Preset] = MappingProxyType({
    # Chosen for weights/demo.pt on the uav-val and real-val suites (weights/README.md): a weaker
    # window, a box size that follows the network's answer slowly (its size answer on real
    # imagery is the weak part), a search crop that leads the target by three quarters of its
    # last step and is at least four of those steps wide (at most twice its usual side:
    # max_search_widening keeps its default, 2), a size that follows the camera's zoom,
    # measured on the background, a box refined against the first frame's patch of the target
    # where it matches strongly nearby, a centre placed by a correlation filter learnt online
    # on the target where its peak is clear, a box that moves with the target's own points
    # where it strays from them (the points of the box that move unlike the background), and
    # box sides down to 4 px (pysot's floor of 10 px is larger than the smallest UAV targets).
    "demo": Preset(
        summary="the settings chosen for the demo weights (weights/demo.pt) on the validation "
                "suites: a weaker window, a slow size update, a search crop that leads the "
                "target, box sides down to 4 px, and the four aids on (camera_zoom, "
                "correlation_filter, target_flow, box_refine)",
        constants={
            "window_influence": 0.15,
            "penalty_k": 1.0,
            "lr": 0.01,
            "motion_lead": 0.75,
            "search_per_step": 4.0,
            "camera_zoom": 1.0,
            "box_refine": 1.0,
            "min_size": 4.0,
            "correlation_filter": 1.0,
            "target_flow": 1.0,
        },
    ),
})
# The same settings with the presence rule, for footage where the target leaves and comes back:
# it flags a lost target and searches for it, at a cost on footage where the target stays
# (README, "Lost targets").
PRESETS = MappingProxyType({
    **PRESETS,
    "demo-lt": Preset(
        summary="the demo settings with the presence rule on (a lost target is flagged and "
                "searched for over the frame; its constants chosen on uav-lt-val and "
                "real-lt-val)",
        constants={**PRESETS["demo"].constants, "presence": 1.0},
    ),
})


def preset_constants(name: str | None, overrides: Mapping[str, float]) -> dict[str, float]:
    """The constants an export sets: preset ``name``'s (none for ``None``), then ``overrides``
    (the ``--constant`` flags) over them. An unknown name is a ``KeyError``."""
    merged = dict(PRESETS[name].constants) if name is not None else {}
    merged.update(overrides)
    return merged


def presets_help() -> str:
    """One line per preset for ``--help``: its name and what it is."""
    return "; ".join(f"{name}: {preset.summary}" for name, preset in PRESETS.items())
