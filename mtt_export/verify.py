"""Proof that the exported graphs compute what the PyTorch model computes.

Measure: for each graph output, ``max|onnx - torch| / max(max|torch|, 1e-12)``: the largest
absolute difference relative to the output's own scale (its largest magnitude). An export fails
when any output of any graph is above ``TOLERANCE`` on random inputs or along a generated clip.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mtt_runtime.engines.onnx_engine import OnnxEngine
from mtt_runtime.engines.protocol import Engine
from mtt_runtime.manifest import GRAPH_NAMES
from mtt_runtime.tracker import Box, Tracker

from .model import MTTrack
from .reference import TorchEngine

TOLERANCE = 1e-4


class NotFiniteError(ValueError):
    """PyTorch's own output holds NaN or infinity: there is nothing to compare the graphs
    against, and the weights, not the export, are the cause."""


def _largest_weight(model: nn.Module) -> str:
    """Where the weights are extreme: the first tensor holding NaN or infinity, else the one
    of the largest magnitude."""
    worst_name, worst = "", 0.0
    for name, tensor in model.state_dict().items():
        if not tensor.is_floating_point() or not tensor.numel():
            continue
        if not bool(torch.isfinite(tensor).all()):
            return f"{name} holds NaN or infinity"
        value = float(tensor.abs().max())
        if value > worst:
            worst_name, worst = name, value
    return f"its largest weight is {worst_name}, {worst:.1e}"


@contextlib.contextmanager
def weights_named(model: nn.Module) -> Iterator[None]:
    """A :class:`NotFiniteError` inside says where ``model``'s weights are extreme."""
    try:
        yield
    except NotFiniteError as exc:
        raise NotFiniteError(f"{exc} ({_largest_weight(model)})") from None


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
    """Runs every call on both engines, records the differences, and returns the reference's
    result (with the reference's wiring, rules and constants).

    Both engines see identical inputs at every step, so a difference is the graph's alone and
    never an accumulation along the trajectory.
    """

    def __init__(self, reference: Engine, candidate: Engine) -> None:
        self.reference = reference
        self.candidate = candidate
        self.constants = reference.constants
        self.rules = reference.rules
        self.wiring = reference.wiring
        self.diffs = GraphDiffs()

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        ref = self.reference.run(graph, feeds)
        for name, expected in ref.items():
            if not np.isfinite(expected).all():
                raise NotFiniteError(
                    f"PyTorch's own {graph} output {name} is not finite (NaN or infinity), so "
                    "the graphs cannot be checked against it: the checkpoint's weights make "
                    "the network overflow")
        got = self.candidate.run(graph, feeds)
        for name, expected in ref.items():
            self.diffs.record(graph, name, got[name], expected)
        return ref

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        ref = self.reference.roi(feature, centers)
        self.diffs.record("region_of_interest", "window", self.candidate.roi(feature, centers), ref)
        return ref


def compare_random(reference: Engine, candidate: Engine, n: int, seed: int = 0) -> GraphDiffs:
    """Every graph on random crops (and the states they produce) for n targets, and the
    region of interest where the model has one."""
    gen = np.random.default_rng(seed)
    engine = ComparingEngine(reference, candidate)
    c, wiring = engine.constants, engine.wiring
    crop = lambda size: (gen.random((n, 3, size, size)) * 255).astype(np.float32)  # noqa: E731
    state = wiring.initial(engine.run(GRAPH_NAMES[0], wiring.embed_feeds(
        crop(c.template_size), crop(c.search_size))))
    search = crop(c.search_size)
    outputs: dict[str, dict[str, np.ndarray]] = {}
    for graph in GRAPH_NAMES[1:]:
        outputs[graph] = engine.run(graph, wiring.feeds_for(graph, state, outputs, search))
    if "search_feature" in wiring.runtime_outputs:
        centers = gen.uniform(0, c.search_size - 1, size=(n, 2))
        engine.roi(wiring.output("search_feature", outputs), centers)
    return engine.diffs


def compare_along_clip(
    reference: Engine, candidate: Engine, frames: Sequence[np.ndarray], box: Box,
) -> GraphDiffs:
    """Every graph at every step of the runtime tracker's run over ``frames`` on the
    reference engine."""
    engine = ComparingEngine(reference, candidate)
    tracker = Tracker(engine)
    tracker.init(frames[0], box)
    for frame in frames[1:]:
        tracker.update(frame)
    return engine.diffs


def check_diffs(diffs: GraphDiffs) -> GraphDiffs:
    """``diffs``, or ValueError naming the worst output when it is over ``TOLERANCE``."""
    graph, name, worst = diffs.worst()
    if not worst <= TOLERANCE:
        raise ValueError(
            f"{graph} output {name} differs from PyTorch by {worst:.2e} of its scale "
            f"(tolerance {TOLERANCE:.0e})"
        )
    return diffs


def verify_export(
    model: MTTrack, model_dir: Path, frames: Sequence[np.ndarray], box: Box,
    tau: float | None = None,
) -> GraphDiffs:
    """Random inputs (N = 1 and 2) and a clip; raises ValueError naming the worst output
    (:class:`NotFiniteError` where PyTorch's own output is not finite)."""
    with torch.no_grad(), weights_named(model):
        engine = OnnxEngine(model_dir)
        c = engine.constants if tau is None else engine.constants.replace(tau=tau)
        reference = TorchEngine(model, c)
        diffs = compare_random(reference, engine, n=1)
        diffs.merge(compare_random(reference, engine, n=2, seed=1))
        diffs.merge(compare_along_clip(reference, engine, frames, box))
    return check_diffs(diffs)


def box_corner_difference(a: Box, b: Box) -> float:
    """Largest difference of the two boxes' corners (x1, y1, x2, y2), in pixels."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    return max(abs(ax - bx), abs(ay - by), abs(ax + aw - bx - bw), abs(ay + ah - by - bh))


def compare_tracks(
    model: nn.Module, model_dir: str | Path, video: str, box: Box,
    max_frames: int | None = None, tau: float | None = None,
) -> dict:
    """The reference tracker and the runtime over a video, side by side (``mtt-verify``).

    MT-Track's reference is the runtime's state machine on the PyTorch model; TCTrack's is
    TCTrack's own tracker written out (``tctrack.reference``) on the PyTorch model, so the
    comparison covers the runtime's crop and rules too. Either way every graph call of the
    reference is also run on the export and compared."""
    from mtt_runtime.frontends.video import check_box_in_frame, open_source

    from .tctrack.model import TCTrack

    runtime = Tracker(model_dir, tau=tau)
    c = runtime.constants
    step: Callable[[np.ndarray], object]
    if isinstance(model, TCTrack):
        from .tctrack.reference import ReferenceTCTrack, torch_engine

        comparing = ComparingEngine(torch_engine(model, c), runtime.engine)
        tctrack = ReferenceTCTrack(comparing, c)
        start, step = tctrack.init, tctrack.track
    else:
        comparing = ComparingEngine(TorchEngine(model, c), runtime.engine)
        reference = Tracker(comparing)
        start, step = reference.init, reference.update
    worst_box = 0.0
    frames = 0
    with torch.no_grad(), weights_named(model), open_source(video) as source:
        first = source.first_frame()
        check_box_in_frame(box, first.image.shape)
        for frame in source:
            if frames == 0:
                start(frame.image, box)
                runtime.init(frame.image, box)
            else:
                worst_box = max(worst_box, box_corner_difference(
                    step(frame.image).box, runtime.update(frame.image).box  # type: ignore[attr-defined]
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
