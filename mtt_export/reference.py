"""The reference tracker: the runtime's state machine on the PyTorch model.

``TorchEngine`` runs the three tracking steps of :class:`MTTrack` and its own (``grid_sample``)
region of interest; everything else -- crops, decoding, box selection, the tau rule -- is the
runtime's code (``mtt_runtime.tracker``), so a parity test between the two trackers isolates
exactly the exported graphs and the NumPy region of interest.
"""

from __future__ import annotations

import numpy as np
import torch

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.engine import Correlation, Heads, StateBatch
from mtt_runtime.tracker import Tracker

from .model import MTTrack, tracking_constants


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


class TorchEngine:
    """The ``mtt_runtime.engine.Engine`` interface on the eager PyTorch model."""

    def __init__(self, model: MTTrack, constants: TrackingConstants | None = None) -> None:
        self.model = model.eval()
        self.constants = constants or tracking_constants(model)

    @torch.no_grad()
    def embed(self, template_crops: np.ndarray, search_crops: np.ndarray) -> StateBatch:
        t0, s1, s2, memory, previous, history = self.model.embed_template(
            torch.from_numpy(template_crops), torch.from_numpy(search_crops)
        )
        return StateBatch((_np(s1), _np(s2)), _np(t0), _np(memory), _np(previous), _np(history))

    @torch.no_grad()
    def correlate(self, search_crops: np.ndarray, state: StateBatch) -> Correlation:
        t = torch.from_numpy
        corr_map, feature, s1, s2 = self.model.correlate(
            t(search_crops), t(state.backbone[0]), t(state.backbone[1]), t(state.template),
            t(state.memory), t(state.previous),
        )
        return Correlation(_np(corr_map), _np(feature), (_np(s1), _np(s2)))

    @torch.no_grad()
    def refine(self, corr_map: np.ndarray, history: np.ndarray) -> Heads:
        cls, quality, loc, history = self.model.refine(
            torch.from_numpy(corr_map), torch.from_numpy(history)
        )
        return Heads(_np(cls), _np(quality), _np(loc), _np(history))

    @torch.no_grad()
    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        windows = self.model.roi(
            torch.from_numpy(np.ascontiguousarray(feature)),
            torch.from_numpy(np.asarray(centers, np.float32)),
        )
        return _np(windows)


def reference_tracker(model: MTTrack, tau: float | None = None) -> Tracker:
    """The PyTorch oracle: a runtime ``Tracker`` whose engine is the eager model."""
    constants = tracking_constants(model) if tau is None else tracking_constants(model, tau=tau)
    return Tracker(TorchEngine(model, constants))
