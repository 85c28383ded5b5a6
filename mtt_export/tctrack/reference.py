"""A reference TCTrack tracker: TCTrack's own ``TCTrackTracker`` logic over the three graphs.

It follows ``pysot/tracker/tctrack_tracker.py`` step by step (crop, score, penalty, window,
size rate, clipping) with the numbers of ``settings``; the network runs behind a
:class:`GraphEngine` (PyTorch, :func:`torch_engine`, or the exported graphs), so the same
tracker is the oracle the runtime's ``Tracker`` is compared with.

The crop is pysot's ``get_subwindow`` written out here as pysot does it (pad the whole frame,
slice, resize), independently of the runtime's :mod:`mtt_runtime.subwindow`, which is tested
against it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from mtt_runtime.constants import TrackingConstants
from mtt_runtime.tracking_rules import TrackingRules

from ..reference import TorchGraphEngine
from .export import CORRELATE, EMBED, PLANS, REFINE, state_wiring
from .model import TCTrack
from .settings import TCTRACK_RULES, tctrack_constants

Box = tuple[float, float, float, float]
STATE_NAMES = ("backbone_state1", "backbone_state2", "template", "context")


class GraphEngine(Protocol):
    """Runs one of the three graphs: inputs and outputs by their manifest names."""

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


def torch_engine(model: TCTrack, constants: TrackingConstants | None = None) -> TorchGraphEngine:
    """The three graphs as the PyTorch model computes them, wired as TCTrack's export is (so
    the runtime's ``Tracker`` runs on it too)."""
    return TorchGraphEngine(model, PLANS, constants or tctrack_constants(model), TCTRACK_RULES,
                            state_wiring)


def get_subwindow(image: np.ndarray, pos: Sequence[float], model_sz: int, original_sz: int,
                  avg_chans: np.ndarray) -> np.ndarray:
    """pysot's crop: (3, model_sz, model_sz) float32 of the ``original_sz`` window at ``pos``.

    The window's first pixel is ``floor(pos - (original_sz + 1) / 2 + 0.5)``; the frame is
    padded where the window leaves it, the padding set to ``avg_chans`` in a uint8 image (so
    truncated), and the window is resized with ``cv2.resize`` unless it already has the size.
    """
    rows, cols, channels = image.shape
    c = (original_sz + 1) / 2
    xmin = math.floor(pos[0] - c + 0.5)
    ymin = math.floor(pos[1] - c + 0.5)
    xmax, ymax = xmin + original_sz - 1, ymin + original_sz - 1
    left, top = max(0, -xmin), max(0, -ymin)
    right, bottom = max(0, xmax - cols + 1), max(0, ymax - rows + 1)
    xmin, xmax, ymin, ymax = xmin + left, xmax + left, ymin + top, ymax + top
    if top or bottom or left or right:
        padded = np.zeros((rows + top + bottom, cols + left + right, channels), np.uint8)
        padded[top:top + rows, left:left + cols] = image
        padded[:top, left:left + cols] = avg_chans
        padded[top + rows:, left:left + cols] = avg_chans
        padded[:, :left] = avg_chans
        padded[:, left + cols:] = avg_chans
        patch = padded[ymin:ymax + 1, xmin:xmax + 1]
    else:
        patch = image[ymin:ymax + 1, xmin:xmax + 1]
    if model_sz != original_sz:
        patch = cv2.resize(patch, (model_sz, model_sz))
    return patch.transpose(2, 0, 1).astype(np.float32)


@dataclass
class TCTrackTarget:
    """One target's tracking state: box, what the first frame fixed, and the graph state."""

    center: np.ndarray  # (2,) cx, cy, frame pixels
    size: np.ndarray  # (2,) w, h
    first_context: float  # the first frame's rounded s_z (TCTrack's scaleaa)
    fill: np.ndarray  # (3,) the first frame's channel mean
    tensors: dict[str, np.ndarray] = field(default_factory=dict)  # STATE_NAMES, batch axis 1


@dataclass(frozen=True)
class TCTrackResult:
    box: Box  # x, y, w, h (cx - w/2, cy - h/2)
    score: float  # TCTrack's best_score
    cell: int  # the selected cell, row-major


class ReferenceTCTrack:
    """``TCTrackTracker``: ``init(frame, box)``, then ``track(frame)`` per frame."""

    def __init__(self, engine: GraphEngine, constants: TrackingConstants | None = None,
                 rules: TrackingRules = TCTRACK_RULES) -> None:
        self.engine = engine
        self.c = constants or tctrack_constants()
        self.rules = rules
        hanning = np.hanning(self.c.score_size)
        self.window = np.outer(hanning, hanning).flatten()
        size = self.c.score_size
        cells = self.c.head_stride * np.linspace(0, size - 1, size) + self.c.head_offset
        self.grid_x = np.tile(cells - self.c.search_size // 2, size).reshape(-1)
        self.grid_y = np.tile((cells - self.c.search_size // 2).reshape(-1, 1), size).reshape(-1)
        self.target: TCTrackTarget | None = None

    def _context(self, size: np.ndarray) -> float:
        pad = self.c.context_amount * np.sum(size)
        return float(np.sqrt((size[0] + pad) * (size[1] + pad)))

    def init(self, image: np.ndarray, box: Box) -> None:
        c = self.c
        center = np.array([box[0] + (box[2] - 1) / 2, box[1] + (box[3] - 1) / 2])
        size = np.array([box[2], box[3]], dtype=np.float64)
        s_z = int(round(self._context(size)))  # Python's round: half to even, as pysot's
        fill = np.mean(image, axis=(0, 1))
        z = get_subwindow(image, center, c.template_size, s_z, fill)
        s_x = s_z * (c.search_size / c.template_size)
        x = get_subwindow(image, center, c.search_size, int(round(s_x)), fill)
        out = self.engine.run(EMBED, {"template_crop": z[None], "search_crop": x[None]})
        self.target = TCTrackTarget(center, size, float(s_z), fill,
                                    {n: out[n] for n in STATE_NAMES})

    def _boxes(self, loc: np.ndarray) -> np.ndarray:
        """(4, 121) cx offset, cy offset, w, h in crop pixels (``generate_anchor``)."""
        x = loc[0].copy()
        x[x <= -1] = -self.c.loc_clip
        x[x >= 1] = self.c.loc_clip
        shap = (np.log(1 + x) - np.log(1 - x)) / 2 * self.c.loc_scale
        left, right, top, bottom = (shap[k].reshape(-1) for k in range(4))
        w, h = left + right, top + bottom
        floor = self.rules.min_decoded_side
        return np.stack([self.grid_x - left + w / 2, self.grid_y - top + h / 2,
                         np.maximum(floor, w), np.maximum(floor, h)])

    def _scores(self, cls: np.ndarray, quality: np.ndarray) -> np.ndarray:
        logits = cls[0].reshape(2, -1)
        e = np.exp(logits - logits.max(axis=0, keepdims=True))
        foreground = e[1] / e.sum(axis=0)
        w_cls, w_quality = self.rules.score_weights
        return (foreground * w_cls + quality.reshape(-1) * w_quality) / 2

    def track(self, image: np.ndarray) -> TCTrackResult:
        if self.target is None:
            raise RuntimeError("call init(frame, box) before track(frame)")
        t, c, eps = self.target, self.c, self.rules.ratio_eps
        s_z = self._context(t.size)
        area = self.rules.large_target_area  # TCTrack's cfg.TRACK.strict
        if area > 0 and t.size[0] * t.size[1] > area * image.shape[0] * image.shape[1]:
            s_z = t.first_context
        scale_z = c.template_size / s_z
        s_x = s_z * (c.search_size / c.template_size)
        x = get_subwindow(image, t.center, c.search_size, int(round(s_x)), t.fill)

        corr = self.engine.run(CORRELATE, {"search_crop": x[None], **{
            n: t.tensors[n] for n in ("backbone_state1", "backbone_state2", "template")}})
        heads = self.engine.run(REFINE, {"correlation_map": corr["correlation_map"],
                                         "context": t.tensors["context"]})
        boxes = self._boxes(heads["loc"])
        score = self._scores(heads["cls"], heads["quality"])

        def change(r: np.ndarray) -> np.ndarray:
            return np.maximum(r, 1.0 / (r + eps))

        def sz(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
            pad = (w + h) * 0.5
            return np.sqrt((w + pad) * (h + pad))

        s_c = change(sz(boxes[2], boxes[3]) / sz(t.size[0] * scale_z, t.size[1] * scale_z))
        r_c = change((t.size[0] / (t.size[1] + eps)) / (boxes[2] / (boxes[3] + eps)))
        penalty = np.exp(-(r_c * s_c - 1) * c.penalty_k)
        pscore = penalty * score
        pscore = pscore * (1 - c.window_influence) + self.window * c.window_influence
        best = int(np.argmax(pscore))
        bbox = boxes[:, best] / scale_z
        lr = penalty[best] * score[best] * c.lr
        if self.rules.lr_clip:
            lr = min(max(lr, 0.0), 1.0)
        cx, cy = bbox[0] + t.center[0], bbox[1] + t.center[1]
        width = t.size[0] * (1 - lr) + bbox[2] * lr
        height = t.size[1] * (1 - lr) + bbox[3] * lr
        rows, cols = image.shape[:2]
        cx, cy = max(0.0, min(cx, cols)), max(0.0, min(cy, rows))
        width = max(c.min_size, min(width, cols))
        height = max(c.min_size, min(height, rows))

        t.center = np.array([cx, cy])
        t.size = np.array([width, height])
        t.tensors = {
            "backbone_state1": corr["backbone_state1_next"],
            "backbone_state2": corr["backbone_state2_next"],
            "template": t.tensors["template"],
            "context": heads["context_next"],
        }
        box = (float(cx - width / 2), float(cy - height / 2), float(width), float(height))
        return TCTrackResult(box, float(score[best]), best)


def reference_tctrack(model: TCTrack, constants: TrackingConstants | None = None
                      ) -> ReferenceTCTrack:
    """The PyTorch oracle: TCTrack's tracker on the eager model."""
    return ReferenceTCTrack(torch_engine(model, constants), constants)
