"""int8 graphs by static quantization, calibrated on real frames.

``quantize_model(model_dir, frames)`` writes ``<graph>.int8.onnx`` beside each fp32 graph and
lists them, with their SHA-256, under the manifest's ``variants.int8``
(``mtt_runtime.engines.variants``).

Calibration inputs are what the graphs see when tracking: the fp32 tracker (the runtime's own
crop code, on the fp32 graphs) runs over the calibration frames, and a recording engine keeps
every feed of every graph call: crops, and the state tensors those fp32 graphs produced.
onnxruntime's ``quantize_static`` then takes activation ranges from them (QDQ format, per-channel
int8 weights, uint8 activations), on convolutions only, each range cut at the 99.999th
percentile of the tensor's magnitudes (``METHOD``). These stay fp32:

- the last convolution of each head (cls, quality, loc): a quantized head is a known failure of
  int8 Siamese trackers (the scores decide the box);
- the convolution that makes the correlation map from the depth-wise correlation: its input has
  a range that uint8 cannot hold (quantized, the map was 7 % off and boxes grew by a third over
  150 frames of the demo weights);
- the convolutions on pooled descriptors (the temporal convolutions' calibration path);
- ``template_embed``, which runs once per track, and ``mutual_transformer``, a tenth of the
  frame's graph time: the variant lists their fp32 graphs (quantized, they moved the demo's
  boxes for little per-frame gain).

Calibrated ranges are widened (``HEADROOM``), and products that a convolution reads (the
temporal convolutions' scaled inputs) get ranges symmetric about zero: ranges fitted tightly to
a few calibration frames clip what other footage gives, and the clipped descriptors and search
feature feed every later frame.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    create_calibrator,
    quantize_static,
)

from mtt_runtime.atomic_output import write_text
from mtt_runtime.engines.onnx_engine import OnnxEngine, SessionConfig
from mtt_runtime.engines.variants import VARIANTS_KEY
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.manifest import (
    GRAPH_NAMES,
    MANIFEST_NAME,
    load_manifest,
    sha256_of,
    split_binding,
)
from mtt_runtime.tracker import Box, Tracker

from .verify import relative_difference

VARIANT = "int8"
# Ops that end a head's path back from its output: the layer that computes the head.
HEAD_OPS = ("Conv", "ConvTranspose", "Gemm", "MatMul")
HEAD_OUTPUTS = ("cls", "quality", "loc")
# Convolutions are 95 % of the graph time; quantizing the attention MatMuls and the element-wise
# ops as well cost accuracy (the correlation map 48 % off) for little time.
QUANTIZED_OPS: tuple[str, ...] | None = ("Conv",)
# The graphs the variant quantizes; the others it takes as they are. The transformer is a tenth
# of the frame's graph time, and quantized it moved the demo's uav-test AUC 0.013 off fp32
# (0.004 with it at fp32).
QUANTIZED_GRAPHS = ("temporal_correlation",)
# Why each of the others stays fp32, as mtt-export reports it.
KEPT_FP32 = {"template_embed": "runs once per track",
             "mutual_transformer": "runs every frame; kept fp32 for accuracy"}
# Calibration tracks restart every this many frames, so template_embed is calibrated on more
# than one frame and every track is short enough to stay on what it started on.
SEGMENT = 4
TARGETS = 3  # targets per calibration frame (one batch)
CALIBRATION_FRAMES = 64
# At most this many feeds of each graph, one in four, are held out of calibration to measure
# the int8 graph against fp32.
HELD_OUT = 4
# Activation ranges are stretched this much past what calibration saw: footage other than the
# calibration frames reaches past the calibrated maxima (the search feature by up to 1.7x on one
# clip), and a clipped feature carries its error into every later frame's memory. 1.5 clips
# such peaks a little and keeps more resolution than wider ranges did (2 and 3 put the heads
# further from fp32 on the test clips).
HEADROOM = 1.5
# How calibration turns the feeds into ranges. Percentile drops the rare extremes that a few
# dozen feeds happen to hold: on the validation suites (real-val, uav-val and their long-term
# versions) its int8 tracks stayed nearer fp32's than min-max ranges did.
METHOD = "percentile"


class QuantizeError(MttError):
    """Quantization could not run or write its graphs."""


class RecordingEngine:
    """An engine that runs ``inner`` and keeps a copy of every call's feeds, by tensor name."""

    def __init__(self, inner: OnnxEngine) -> None:
        self.inner = inner
        self.constants = inner.constants
        self.rules = inner.rules
        self.wiring = inner.wiring
        self.feeds: dict[str, list[dict[str, np.ndarray]]] = {g: [] for g in GRAPH_NAMES}

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.feeds[graph].append({k: np.array(v) for k, v in feeds.items()})
        return self.inner.run(graph, feeds)

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        return self.inner.roi(feature, centers)


def default_boxes(frame_shape: tuple[int, ...], n: int = TARGETS) -> list[Box]:
    """``n`` square boxes a sixth of the short side across, at the centre and either side:
    calibration frames come without boxes, and the ranges depend on crop content, not on which
    object is tracked."""
    height, width = frame_shape[:2]
    side = max(8.0, min(height, width) / 6.0)
    boxes = []
    for i in range(n):
        cx = width * (0.5 + 0.25 * ((i + 1) // 2) * (1 if i % 2 else -1))
        cy = height * 0.5
        boxes.append((min(max(cx - side / 2, 0.0), width - side),
                      min(max(cy - side / 2, 0.0), height - side), side, side))
    return boxes


def collect_feeds(
    model_dir: Path, frames: Iterable[np.ndarray], boxes: Sequence[Box] | None = None,
    segment: int = SEGMENT, threads: int = 0,
) -> dict[str, list[dict[str, np.ndarray]]]:
    """Every graph's feeds while the fp32 tracker follows ``boxes`` (default: ``default_boxes``)
    through ``frames``, restarting on the current frame every ``segment`` frames."""
    engine = RecordingEngine(OnnxEngine(model_dir, SessionConfig(threads)))
    tracker = Tracker(engine)
    states = None
    for i, frame in enumerate(frames):
        if i % segment == 0:
            states = tracker.start(frame, list(boxes or default_boxes(frame.shape)))
        else:
            assert states is not None
            states, _ = tracker.advance(frame, states)
    if not engine.feeds["temporal_correlation"]:
        raise QuantizeError("calibration needs at least 2 frames")
    return engine.feeds


def calibration_frames(data: str | Path, limit: int = CALIBRATION_FRAMES) -> list[np.ndarray]:
    """Up to ``limit`` frames of ``data`` (a video or a folder of images), evenly spaced when it
    holds more; one-line InputError when it cannot be read or has fewer than 2."""
    from mtt_runtime.frontends.video import open_source

    if limit < 2:
        raise InputError(f"--calibrate-frames must be at least 2, got {limit}")
    try:
        with open_source(str(data), on_bad_frame=lambda index, reason: None) as source:
            total = source.frame_count
            wanted = None
            if total is not None and total > limit:
                # Runs of consecutive frames spread over the source: tracks need neighbours.
                starts = np.linspace(0, total - SEGMENT, max(limit // SEGMENT, 1)).astype(int)
                wanted = {int(s) + k for s in starts for k in range(SEGMENT)}
            frames = []
            for frame in source:
                if wanted is None or frame.index in wanted:
                    frames.append(frame.image)
                if len(frames) >= limit:
                    break
    except InputError as exc:
        raise InputError(f"--calibrate {data}: {exc}") from None
    if len(frames) < 2:
        raise InputError(f"--calibrate {data}: {len(frames)} frame(s); at least 2 are needed")
    return frames


class _Feeds(CalibrationDataReader):
    def __init__(self, feeds: Sequence[dict[str, np.ndarray]]) -> None:
        self._feeds = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._feeds, None)


def calibrated_ranges(fp32: Path, feeds: Sequence[dict[str, np.ndarray]],
                      method: CalibrationMethod, op_types: Sequence[str] | None,
                      ) -> dict[str, tuple[float, float]]:
    """The (min, max) over ``feeds`` of every tensor the calibrator records for ``op_types``
    (with the default ``("Conv",)``, the tensors quantize_static quantizes)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="mtt-calib.") as work:
        calibrator = create_calibrator(
            fp32, list(op_types) if op_types else None,
            augmented_model_path=str(Path(work) / "augmented.onnx"),
            calibrate_method=method, providers=["CPUExecutionProvider"])
        calibrator.collect_data(_Feeds(feeds))
        data = calibrator.compute_data()
    return {name: (float(np.min(td.range_value[0])), float(np.max(td.range_value[1])))
            for name, td in data.data.items()}


def widened_ranges(ranges: dict[str, tuple[float, float]], headroom: float,
                   signed: Collection[str] = ()) -> dict[str, list[dict[str, np.float32]]]:
    """TensorQuantOverrides that stretch each range ``headroom`` times away from zero; the
    ``signed`` tensors get a range symmetric about zero whatever signs calibration saw."""
    overrides = {}
    for name, (lo, hi) in ranges.items():
        lo, hi = min(lo, 0.0) * headroom, max(hi, 0.0) * headroom
        if name in signed:
            lo, hi = -max(-lo, hi), max(-lo, hi)
        overrides[name] = [{"rmin": np.float32(lo), "rmax": np.float32(hi)}]
    return overrides


def product_tensors(graph: onnx.ModelProto) -> set[str]:
    """Outputs of Mul nodes that a convolution reads: the temporal convolutions' inputs scaled
    by their calibration, whose sign follows the frame's descriptor, not the pixels (a few
    calibration frames can show only positive values where other footage gives negative ones)."""
    conv_inputs = {i for n in graph.graph.node if n.op_type == "Conv" for i in n.input}
    return {o for n in graph.graph.node if n.op_type == "Mul" for o in n.output
            if o in conv_inputs}


def descriptor_convs(graph: onnx.ModelProto) -> list[str]:
    """Convolutions whose output is 1 in every spatial dimension: they run on pooled
    per-channel descriptors, cost nothing next to the feature maps', and their ranges follow
    whole-frame statistics that calibration frames cover poorly."""
    inferred = onnx.shape_inference.infer_shapes(graph)
    shapes = {v.name: [d.dim_value if d.HasField("dim_value") else None
                       for d in v.type.tensor_type.shape.dim]
              for v in [*inferred.graph.value_info, *inferred.graph.output]}
    found = []
    for node in graph.graph.node:
        shape = shapes.get(node.output[0])
        if node.op_type == "Conv" and shape and len(shape) > 2 and all(
                d == 1 for d in shape[2:]):
            found.append(node.name)
    return found


def head_nodes(graph: onnx.ModelProto, outputs: Iterable[str]) -> list[str]:
    """The names of the last HEAD_OPS node on every path back from each of ``outputs``."""
    producer = {o: n for n in graph.graph.node for o in n.output}
    found: list[str] = []
    for name in outputs:
        stack, seen = [name], set()
        while stack:
            tensor = stack.pop()
            node = producer.get(tensor)
            if node is None or id(node) in seen:
                continue
            seen.add(id(node))
            if node.op_type in HEAD_OPS:
                if node.name not in found:
                    found.append(node.name)
                continue
            stack.extend(node.input)
    return found


@dataclass
class QuantizeReport:
    """What was written, and how far each int8 graph's outputs are from fp32 on held-out feeds
    (``verify.relative_difference``: max |int8 - fp32| / max |fp32|)."""

    files: dict[str, str] = field(default_factory=dict)
    fp32_nodes: dict[str, list[str]] = field(default_factory=dict)
    calibration: dict[str, int] = field(default_factory=dict)  # graph -> feeds used
    parity: dict[str, dict[str, float]] = field(default_factory=dict)


def _parity(fp32: Path, int8: Path, feeds: Sequence[dict[str, np.ndarray]]) -> dict[str, float]:
    import onnxruntime as ort

    opts = SessionConfig().session_options()
    a = ort.InferenceSession(str(fp32), opts, providers=["CPUExecutionProvider"])
    b = ort.InferenceSession(str(int8), opts, providers=["CPUExecutionProvider"])
    names = [o.name for o in a.get_outputs()]
    worst = dict.fromkeys(names, 0.0)
    for feed in feeds:
        for n, x, y in zip(names, a.run(names, feed), b.run(names, feed), strict=True):
            worst[n] = max(worst[n], relative_difference(y, x))
    return worst


def quantize_model(
    model_dir: str | Path,
    frames: Iterable[np.ndarray],
    boxes: Sequence[Box] | None = None,
    method: str = METHOD,
    progress: Callable[[str], None] = lambda _: None,
    source: str | dict[str, Any] = "",
    op_types: Sequence[str] | None = QUANTIZED_OPS,
    exclude: Sequence[str] = (),
    graphs: Sequence[str] = QUANTIZED_GRAPHS,
    headroom: float = HEADROOM,
) -> QuantizeReport:
    """Write the int8 graphs of ``model_dir`` (calibrated on ``frames``) and list them in its
    manifest, which is replaced atomically; the fp32 graphs are left as they are.

    ``op_types``: the op types quantized (None: all that onnxruntime can); ``exclude``: more
    node names kept fp32; ``graphs``: which graphs get an int8 version; ``headroom``: how far
    past the calibrated ranges the int8 ranges reach (at least 1); ``source``: what the frames
    were, as the manifest records it (``calibration.CalibrationSet.record``, or a path)."""
    model_dir = Path(model_dir)
    manifest = load_manifest(model_dir)
    methods = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
               "entropy": CalibrationMethod.Entropy}
    if method not in methods:
        raise QuantizeError(f"calibration method {method!r}: not one of {', '.join(methods)}")
    if not (math.isfinite(headroom) and headroom >= 1.0):
        raise QuantizeError(f"headroom {headroom}: must be at least 1")
    progress("tracking the calibration frames with the fp32 graphs")
    feeds = collect_feeds(model_dir, frames, boxes)
    report = QuantizeReport()
    correlation_map = next(split_binding(src)[1] for src, dst in manifest.feeds.items()
                           if split_binding(dst)[0] == GRAPH_NAMES[2])
    # Per graph, the outputs whose last layer stays fp32.
    exact = {GRAPH_NAMES[1]: [correlation_map],
             GRAPH_NAMES[2]: [manifest.runtime_outputs[h].partition(":")[2]
                              for h in HEAD_OUTPUTS]}
    for name in GRAPH_NAMES:
        fp32 = model_dir / manifest.graphs[name].file
        if name not in graphs:
            report.files[name] = fp32.name
            continue
        out = fp32.with_name(f"{fp32.stem}.{VARIANT}.onnx")
        samples = feeds[name]
        n_held = min(HELD_OUT, len(samples) // 4)
        calib, held = samples[:len(samples) - n_held], samples[len(samples) - n_held:] or samples
        proto = onnx.load(str(fp32))
        keep = [*head_nodes(proto, exact.get(name, [])), *descriptor_convs(proto)]
        progress(f"quantizing {name} ({len(calib)} calibration feeds, fp32: {', '.join(keep)})")
        # onnxruntime's histogram calibrators print their progress and its quantizer logs advice
        # on the root logger: keep the command's output ours.
        with contextlib.redirect_stdout(io.StringIO()), _root_log_level(logging.ERROR):
            try:
                _quantize(fp32, out, calib, methods[method], op_types, headroom, proto,
                          [*keep, *exclude])
            except Exception as exc:  # onnxruntime's quantizer raises many types
                out.unlink(missing_ok=True)
                raise QuantizeError(f"quantizing {name} failed: {exc}") from None
        report.files[name] = out.name
        report.fp32_nodes[name] = keep
        report.calibration[name] = len(calib)
        report.parity[name] = _parity(fp32, out, held)
    _write_variant(model_dir, report, method, source, headroom)
    return report


@contextlib.contextmanager
def _root_log_level(level: int) -> Iterator[None]:
    """The root logger at ``level`` for the block, as it was after."""
    root = logging.getLogger()
    previous = root.level
    root.setLevel(level)
    try:
        yield
    finally:
        root.setLevel(previous)


def _quantize(fp32: Path, out: Path, calib: Sequence[dict[str, np.ndarray]],
              method: CalibrationMethod, op_types: Sequence[str] | None, headroom: float,
              proto: onnx.ModelProto, fp32_nodes: list[str]) -> None:
    # quantize_static calibrates again, by min-max, the cheapest pass: these overrides replace
    # every range it finds.
    overrides = widened_ranges(calibrated_ranges(fp32, calib, method, op_types), headroom,
                               product_tensors(proto))
    quantize_static(
        str(fp32), str(out), _Feeds(calib),
        quant_format=QuantFormat.QDQ, per_channel=True,
        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
        calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=fp32_nodes,
        op_types_to_quantize=list(op_types) if op_types else None,
        calibration_providers=["CPUExecutionProvider"],
        extra_options={"TensorQuantOverrides": overrides},
    )


def _write_variant(model_dir: Path, report: QuantizeReport, method: str,
                   source: str | dict[str, Any],
                   headroom: float) -> None:
    path = model_dir / MANIFEST_NAME
    raw = json.loads(path.read_text())
    raw.setdefault(VARIANTS_KEY, {})[VARIANT] = {
        "graphs": {name: {"file": f, "sha256": sha256_of(model_dir / f)}
                   for name, f in report.files.items()},
        "method": "onnxruntime quantize_static, QDQ, per-channel int8 weights, uint8 "
                  f"activations, {method} calibration, ranges widened {headroom}x",
        "quantized_graphs": [n for n in report.files if n in report.calibration],
        "calibration": {"source": source, "feeds": report.calibration},
        "fp32_nodes": report.fp32_nodes,
        "parity": report.parity,
    }
    write_text(path, json.dumps(raw, indent=2) + "\n")
