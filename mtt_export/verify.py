"""Proof that the exported graphs compute what the PyTorch model computes.

Measure: for each graph output, ``max|onnx - torch| / max(max|torch|, 1e-12)``: the largest
absolute difference relative to the output's own scale (its largest magnitude). An export fails
when any output of any graph is above ``TOLERANCE`` on random inputs or along a generated clip.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mtt_runtime.engine import Correlation, Heads, OnnxEngine, StateBatch
from mtt_runtime.tracker import Box, Tracker

from .model import MTTrack
from .reference import TorchEngine

TOLERANCE = 1e-4


def relative_difference(actual: np.ndarray, expected: np.ndarray) -> float:
    """max|actual - expected| / max(max|expected|, 1e-12); inf on a shape mismatch or NaN."""
    if actual.shape != expected.shape:
        return float("inf")
    scale = max(float(np.max(np.abs(expected))) if expected.size else 0.0, 1e-12)
    diff = float(np.max(np.abs(actual.astype(np.float64) - expected))) if expected.size else 0.0
    return diff / scale if np.isfinite(diff) else float("inf")


@dataclass
class GraphDiffs:
    """Largest relative (and absolute) difference seen per graph output."""

    outputs: dict[str, dict[str, float]] = field(default_factory=dict)
    absolute: dict[str, float] = field(default_factory=dict)  # per graph

    def record(self, graph: str, name: str, actual: np.ndarray, expected: np.ndarray) -> None:
        d = relative_difference(actual, expected)
        per = self.outputs.setdefault(graph, {})
        per[name] = max(per.get(name, 0.0), d)
        if actual.shape == expected.shape and expected.size:
            a = float(np.max(np.abs(actual.astype(np.float64) - expected)))
            self.absolute[graph] = max(self.absolute.get(graph, 0.0), a)

    def per_graph(self) -> dict[str, float]:
        return {g: max(v.values()) for g, v in self.outputs.items()}

    def worst(self) -> tuple[str, str, float]:
        return max(
            ((g, n, d) for g, v in self.outputs.items() for n, d in v.items()),
            key=lambda item: item[2],
        )

    def merge(self, other: GraphDiffs) -> None:
        for g, v in other.outputs.items():
            for n, d in v.items():
                per = self.outputs.setdefault(g, {})
                per[n] = max(per.get(n, 0.0), d)
        for g, a in other.absolute.items():
            self.absolute[g] = max(self.absolute.get(g, 0.0), a)


class ComparingEngine:
    """Runs every call on both engines, records the differences, and returns PyTorch's result.

    Both engines see identical inputs at every step, so a difference is the graph's alone and
    never an accumulation along the trajectory.
    """

    def __init__(self, reference: TorchEngine, candidate: OnnxEngine) -> None:
        self.reference = reference
        self.candidate = candidate
        self.constants = reference.constants
        self.diffs = GraphDiffs()

    def embed(self, template_crops: np.ndarray, search_crops: np.ndarray) -> StateBatch:
        ref = self.reference.embed(template_crops, search_crops)
        got = self.candidate.embed(template_crops, search_crops)
        g = "template_embed"
        for i, (a, b) in enumerate(zip(got.backbone, ref.backbone, strict=True)):
            self.diffs.record(g, f"backbone_state{i + 1}", a, b)
        for name in ("template", "memory", "previous", "history"):
            self.diffs.record(g, name, getattr(got, name), getattr(ref, name))
        return ref

    def correlate(self, search_crops: np.ndarray, state: StateBatch) -> Correlation:
        ref = self.reference.correlate(search_crops, state)
        got = self.candidate.correlate(search_crops, state)
        g = "temporal_correlation"
        self.diffs.record(g, "correlation_map", got.corr_map, ref.corr_map)
        self.diffs.record(g, "search_feature", got.feature, ref.feature)
        for i, (a, b) in enumerate(zip(got.backbone, ref.backbone, strict=True)):
            self.diffs.record(g, f"backbone_state{i + 1}_next", a, b)
        return ref

    def refine(self, corr_map: np.ndarray, history: np.ndarray) -> Heads:
        ref = self.reference.refine(corr_map, history)
        got = self.candidate.refine(corr_map, history)
        g = "mutual_transformer"
        for name in ("cls", "quality", "loc", "history"):
            self.diffs.record(g, name, getattr(got, name), getattr(ref, name))
        return ref

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        ref = self.reference.roi(feature, centers)
        self.diffs.record("region_of_interest", "window", self.candidate.roi(feature, centers), ref)
        return ref


def compare_random(model: MTTrack, onnx_engine: OnnxEngine, n: int, seed: int = 0) -> GraphDiffs:
    """Every graph on random crops (and the states they produce) for n targets."""
    gen = np.random.default_rng(seed)
    c = onnx_engine.constants
    engine = ComparingEngine(TorchEngine(model, c), onnx_engine)
    crop = lambda size: (gen.random((n, 3, size, size)) * 255).astype(np.float32)  # noqa: E731
    state = engine.embed(crop(c.template_size), crop(c.search_size))
    corr = engine.correlate(crop(c.search_size), state)
    engine.refine(corr.corr_map, state.history)
    centers = gen.uniform(0, c.search_size - 1, size=(n, 2))
    engine.roi(corr.feature, centers)
    return engine.diffs


def compare_along_clip(
    model: MTTrack, onnx_engine: OnnxEngine, frames: Sequence[np.ndarray], box: Box,
    tau: float | None = None,
) -> GraphDiffs:
    """Every graph at every step of the reference tracker's run over ``frames``."""
    c = onnx_engine.constants if tau is None else onnx_engine.constants.replace(tau=tau)
    engine = ComparingEngine(TorchEngine(model, c), onnx_engine)
    tracker = Tracker(engine)
    tracker.init(frames[0], box)
    for frame in frames[1:]:
        tracker.update(frame)
    return engine.diffs


def verify_export(
    model: MTTrack, model_dir: Path, frames: Sequence[np.ndarray], box: Box,
    tau: float | None = None,
) -> GraphDiffs:
    """Random inputs (N = 1 and 2) and a clip; raises ValueError naming the worst output."""
    with torch.no_grad():
        engine = OnnxEngine(model_dir)
        diffs = compare_random(model, engine, n=1)
        diffs.merge(compare_random(model, engine, n=2, seed=1))
        diffs.merge(compare_along_clip(model, engine, frames, box, tau=tau))
    graph, name, worst = diffs.worst()
    if not worst <= TOLERANCE:
        raise ValueError(
            f"{graph} output {name} differs from PyTorch by {worst:.2e} of its scale "
            f"(tolerance {TOLERANCE:.0e})"
        )
    return diffs


def box_corner_difference(a: Box, b: Box) -> float:
    """Largest difference of the two boxes' corners (x1, y1, x2, y2), in pixels."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    return max(abs(ax - bx), abs(ay - by), abs(ax + aw - bx - bw), abs(ay + ah - by - bh))


def compare_tracks(
    model: MTTrack, model_dir: str | Path, video: str, box: Box,
    max_frames: int | None = None, tau: float | None = None,
) -> dict:
    """The reference tracker and the runtime over a video, side by side (``mtt-verify``)."""
    from mtt_runtime.frontends.video import check_box_in_frame, open_source

    runtime = Tracker(model_dir, tau=tau)
    onnx_engine = runtime.engine
    c = runtime.constants
    comparing = ComparingEngine(TorchEngine(model, c), onnx_engine)  # type: ignore[arg-type]
    reference = Tracker(comparing)
    worst_box = 0.0
    frames = 0
    with torch.no_grad(), open_source(video) as source:
        first = source.first_frame()
        check_box_in_frame(box, first.image.shape)
        for frame in source:
            if frames == 0:
                reference.init(frame.image, box)
                runtime.init(frame.image, box)
            else:
                worst_box = max(worst_box, box_corner_difference(
                    reference.update(frame.image).box, runtime.update(frame.image).box
                ))
            frames += 1
            if max_frames is not None and frames >= max_frames:
                break
    diffs = comparing.diffs
    graphs = {
        g: {"max_abs_diff": diffs.absolute.get(g, 0.0), "max_rel_diff": rel}
        for g, rel in diffs.per_graph().items()
    }
    return {"frames": frames, "max_box_diff_px": worst_box, "graphs": graphs}
