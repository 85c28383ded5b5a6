"""The reference tracker: the runtime's state machine on the PyTorch model.

``TorchGraphEngine`` runs an export's graph plans on the eager model, inputs and outputs named as
in the exported graphs, with the same state wiring and tracking rules as the export's manifest;
``TorchEngine`` is MT-Track's, with its own (``grid_sample``) region of interest. Everything
else -- crops, decoding, box selection, the tau rule -- is the runtime's code
(``mtt_runtime.tracker``), so a parity test between the two trackers isolates exactly the
exported graphs and the NumPy region of interest.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.engines.state_wiring import StateWiring
from mtt_runtime.manifest import GRAPH_NAMES
from mtt_runtime.tracker import Tracker
from mtt_runtime.tracking_rules import MTT_RULES, TrackingRules

from .export import PLANS, GraphPlan, state_wiring
from .model import MTTrack, tracking_constants


class TorchGraphEngine:
    """The ``mtt_runtime.engines.onnx_engine.Engine`` interface on an eager PyTorch model."""

    def __init__(
        self, model: nn.Module, plans: Sequence[GraphPlan], constants: TrackingConstants,
        rules: TrackingRules,
        wiring_of: Callable[[Callable[[str], tuple[int | str, ...]]], StateWiring],
    ) -> None:
        """``wiring_of`` is the export's ``state_wiring``: given the shape of each template
        graph output it returns the state and bindings the manifest would hold."""
        self.model = model.eval()
        self.constants = constants
        self.rules = rules
        self.plans = {plan.name: plan for plan in plans}
        self.modules = {plan.name: plan.module(model).eval() for plan in plans}  # type: ignore[arg-type]
        # One dry run of the template graph gives the state shapes (batch axis named N).
        c = constants
        embed = self.run(GRAPH_NAMES[0], {
            self.plans[GRAPH_NAMES[0]].inputs[0]:
                np.zeros((1, 3, c.template_size, c.template_size), np.float32),
            self.plans[GRAPH_NAMES[0]].inputs[1]:
                np.zeros((1, 3, c.search_size, c.search_size), np.float32),
        })
        self.wiring = wiring_of(lambda name: ("N", *embed[name].shape[1:]))

    @torch.no_grad()
    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        plan = self.plans[graph]
        args = (torch.from_numpy(np.ascontiguousarray(feeds[n])) for n in plan.inputs)
        outputs = self.modules[graph](*args)
        return {n: t.detach().cpu().numpy() for n, t in zip(plan.outputs, outputs, strict=True)}

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        raise NotImplementedError("this network has no region of interest")


class TorchEngine(TorchGraphEngine):
    """MT-Track's graphs on the eager model, and its ``grid_sample`` region of interest."""

    def __init__(self, model: MTTrack, constants: TrackingConstants | None = None) -> None:
        super().__init__(model, PLANS, constants or tracking_constants(model), MTT_RULES,
                         state_wiring)

    @torch.no_grad()
    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        windows = self.model.roi(
            torch.from_numpy(np.ascontiguousarray(feature)),
            torch.from_numpy(np.asarray(centers, np.float32)),
        )
        return windows.detach().cpu().numpy()


def reference_tracker(model: MTTrack, tau: float | None = None) -> Tracker:
    """The PyTorch oracle: a runtime ``Tracker`` whose engine is the eager model."""
    constants = tracking_constants(model) if tau is None else tracking_constants(model, tau=tau)
    return Tracker(TorchEngine(model, constants))
