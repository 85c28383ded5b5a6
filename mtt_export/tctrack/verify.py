"""Proof that a TCTrack export computes what the PyTorch model computes.

The measure and tolerance are ``mtt_export.verify``'s: for each graph output, the largest
absolute difference relative to the output's largest magnitude, at most ``TOLERANCE``, on random
inputs (N = 1 and 2) and at every step of the reference tracker along a generated clip, both
engines fed the same inputs at every step.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mtt_runtime.graph_runner import GraphRunner

from ..verify import TOLERANCE, GraphDiffs, box_corner_difference
from .export import CORRELATE, EMBED, REFINE
from .model import SEARCH_SIZE, TEMPLATE_SIZE, TCTrack
from .reference import Box, GraphEngine, ReferenceTCTrack, TorchGraphEngine


class ComparingGraphEngine:
    """Runs every graph on both engines, records the differences, returns the reference's."""

    def __init__(self, reference: GraphEngine, candidate: GraphEngine) -> None:
        self.reference = reference
        self.candidate = candidate
        self.diffs = GraphDiffs()

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        ref = self.reference.run(graph, feeds)
        got = self.candidate.run(graph, feeds)
        for name, expected in ref.items():
            self.diffs.record(graph, name, got[name], expected)
        return ref


def compare_random(model: TCTrack, runner: GraphRunner, n: int, seed: int = 0) -> GraphDiffs:
    """Every graph on random crops (and the states they lead to) for n targets."""
    gen = np.random.default_rng(seed)
    engine = ComparingGraphEngine(TorchGraphEngine(model), runner)

    def crop(size: int) -> np.ndarray:
        return (gen.random((n, 3, size, size)) * 255).astype(np.float32)

    state = engine.run(EMBED, {"template_crop": crop(TEMPLATE_SIZE),
                               "search_crop": crop(SEARCH_SIZE)})
    corr = engine.run(CORRELATE, {"search_crop": crop(SEARCH_SIZE), **{
        k: state[k] for k in ("backbone_state1", "backbone_state2", "template")}})
    engine.run(REFINE, {"correlation_map": corr["correlation_map"], "context": state["context"]})
    return engine.diffs


def compare_along_clip(model: TCTrack, runner: GraphRunner, frames: Sequence[np.ndarray],
                       box: Box) -> GraphDiffs:
    """Every graph at every step of the reference tracker's run over ``frames``."""
    engine = ComparingGraphEngine(TorchGraphEngine(model), runner)
    tracker = ReferenceTCTrack(engine, runner.manifest.constants)
    tracker.init(frames[0], box)
    for frame in frames[1:]:
        tracker.track(frame)
    return engine.diffs


def verify_tctrack_export(model: TCTrack, model_dir: Path, frames: Sequence[np.ndarray],
                          box: Box) -> GraphDiffs:
    """Random inputs (N = 1 and 2) and a clip; raises ValueError naming the worst output."""
    with torch.no_grad():
        runner = GraphRunner(model_dir)
        diffs = compare_random(model, runner, n=1)
        diffs.merge(compare_random(model, runner, n=2, seed=1))
        diffs.merge(compare_along_clip(model, runner, frames, box))
    graph, name, worst = diffs.worst()
    if not worst <= TOLERANCE:
        raise ValueError(
            f"{graph} output {name} differs from PyTorch by {worst:.2e} of its scale "
            f"(tolerance {TOLERANCE:.0e})"
        )
    return diffs


def compare_trackers(model: TCTrack, model_dir: str | Path, frames: Sequence[np.ndarray],
                     box: Box) -> dict:
    """The reference tracker on PyTorch and on the exported graphs, each on its own state:
    the largest box-corner difference (pixels) and score difference over the frames."""
    runner = GraphRunner(model_dir)
    on_torch = ReferenceTCTrack(TorchGraphEngine(model), runner.manifest.constants)
    on_graphs = ReferenceTCTrack(runner, runner.manifest.constants)
    on_torch.init(frames[0], box)
    on_graphs.init(frames[0], box)
    worst_box = worst_score = 0.0
    for frame in frames[1:]:
        a, b = on_torch.track(frame), on_graphs.track(frame)
        worst_box = max(worst_box, box_corner_difference(a.box, b.box))
        worst_score = max(worst_score, abs(a.score - b.score))
    return {"frames": len(frames), "max_box_diff_px": worst_box, "max_score_diff": worst_score}
