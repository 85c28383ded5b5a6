"""What runs the three graphs: the ``Engine`` interface every engine implements.

The tracker's state machine (``tracker.py``) talks only to an ``Engine``: it runs one graph at a
time on NumPy arrays with a leading batch axis N, inputs and outputs named as the manifest names
them, and says how its state is wired (``StateWiring``) and which tracking rules it follows.
``OnnxEngine`` and ``OpenVinoEngine`` run the exported graphs; the PyTorch reference trackers in
``mtt_export`` implement the same interface on the PyTorch models, so every tracker shares every
line of crop, decode and update logic and differs only in the network that computes.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..constants import TrackingConstants
from ..tracking_rules import TrackingRules
from .state_wiring import StateWiring

__all__ = ["Engine"]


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
