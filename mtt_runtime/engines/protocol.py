"""What runs the three graphs: the ``Engine`` interface every engine implements.

The tracker's state machine (``tracker.py``) talks only to an ``Engine``: it runs one graph at a
time on NumPy arrays with a leading batch axis N, inputs and outputs named as the manifest names
them, and says how its state is wired (``StateWiring``) and which tracking rules it follows.
``OnnxEngine`` and ``OpenVinoEngine`` run the exported graphs; the PyTorch reference trackers in
``mtt_export`` implement the same interface on the PyTorch models, so every tracker shares every
line of crop, decode and update logic and differs only in the network that computes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..constants import TrackingConstants
from ..errors import ModelError
from ..manifest import Manifest, load_manifest
from ..tracking_rules import TrackingRules, rules_of
from .state_wiring import StateWiring

__all__ = ["Engine", "ModelParts", "model_parts"]


class Engine(Protocol):
    """Runs an export's graphs: inputs and outputs keyed by the manifest's tensor names."""

    constants: TrackingConstants
    rules: TrackingRules
    wiring: StateWiring

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Every output of ``graph`` for these inputs (float32, a leading batch axis N)."""
        ...

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """Region-of-interest windows of the search feature at centres (search-crop pixels)."""
        ...


@dataclass(frozen=True)
class ModelParts:
    """What every engine of a model folder reads from its manifest."""

    manifest: Manifest
    constants: TrackingConstants
    wiring: StateWiring
    rules: TrackingRules


def model_parts(model_dir: Path, manifest: Manifest | None = None) -> ModelParts:
    """The manifest of ``model_dir`` (or ``manifest``, already loaded) and what follows from it;
    ModelError for tracking rules it cannot hold."""
    manifest = manifest or load_manifest(model_dir)
    try:
        rules = rules_of(manifest.extra)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{model_dir}: {exc}") from None
    return ModelParts(manifest, manifest.constants, StateWiring.of(manifest), rules)
