"""The ``Engine`` on onnxruntime: the exported graphs of any architecture.

``OnnxEngine`` runs the three graphs of a model folder (fp32, or the int8 files ``variants``
names) in one onnxruntime session each; ``SessionConfig`` is how those sessions use the cores.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from ..errors import ModelError
from ..manifest import GRAPH_NAMES, GraphSpec, Manifest
from ..memory import roi_windows
from .protocol import model_parts
from .threads import check_threads


@dataclass(frozen=True)
class SessionConfig:
    """How onnxruntime runs the graphs. Defaults: CPU, onnxruntime's own thread count."""

    threads: int = 0  # intra-op threads; 0 lets onnxruntime choose; at most the usable cores
    providers: tuple[str, ...] = ("CPUExecutionProvider",)
    optimization: str = "all"  # disable | basic | extended | all
    # The three sessions have a thread pool each and run one after another on the same cores:
    # a pool that spins after its run takes the cores from the next one (benchmarks/
    # thread_modes.py measures the choices side by side).
    spinning: bool = False

    def __post_init__(self) -> None:
        check_threads(self.threads)

    def session_options(self) -> ort.SessionOptions:
        levels = {
            "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
            "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
            "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
            "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
        }
        if self.optimization not in levels:
            raise ValueError(f"optimization must be one of {', '.join(levels)}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = levels[self.optimization]
        opts.log_severity_level = 3  # warnings from onnxruntime are not the user's business
        opts.add_session_config_entry("session.intra_op.allow_spinning",
                                      "1" if self.spinning else "0")
        return opts


class OnnxEngine:
    """The three exported graphs in onnxruntime, wired by the manifest's bindings."""

    def __init__(
        self, model_dir: str | Path, session: SessionConfig | None = None,
        manifest: Manifest | None = None, graph_files: dict[str, Path] | None = None,
    ) -> None:
        """``graph_files`` runs other graphs with the same tensors (the int8 variant) instead
        of the manifest's fp32 ones."""
        self.model_dir = Path(model_dir)
        parts = model_parts(self.model_dir, manifest)
        self.manifest, self.constants = parts.manifest, parts.constants
        self.wiring, self.rules = parts.wiring, parts.rules
        self.session_config = session or SessionConfig()
        available = set(ort.get_available_providers())
        unknown = [p for p in self.session_config.providers if p not in available]
        if unknown:
            raise ModelError(
                f"execution provider not available: {', '.join(unknown)} "
                f"(available: {', '.join(sorted(available))})"
            )
        opts = self.session_config.session_options()
        self.sessions: dict[str, ort.InferenceSession] = {}
        self.outputs: dict[str, list[str]] = {}
        for name in GRAPH_NAMES:
            path = (graph_files or {}).get(name) or self.model_dir / self.manifest.graphs[name].file
            try:
                self.sessions[name] = ort.InferenceSession(
                    str(path), sess_options=opts, providers=list(self.session_config.providers)
                )
            except Exception as exc:  # onnxruntime raises its own exception types
                raise ModelError(f"onnxruntime cannot load {path}: {exc}") from None
            _check_signature(path, self.sessions[name], self.manifest.graphs[name])
            self.outputs[name] = [t.name for t in self.manifest.graphs[name].outputs]

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        names = self.outputs[graph]
        return dict(zip(names, self.sessions[graph].run(names, feeds), strict=True))

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        return roi_windows(feature, centers, self.constants)


# The manifest's dtype names as onnxruntime spells tensor types.
_ORT_TYPES = {"float32": "tensor(float)", "float64": "tensor(double)", "int64": "tensor(int64)",
              "int32": "tensor(int32)"}


def _check_signature(path: Path, session: ort.InferenceSession, spec: GraphSpec) -> None:
    """ModelError unless the graph's inputs and outputs are the manifest's: the same names,
    ranks, static sizes and types. A graph file swapped for another (its hash updated) would
    otherwise fail on the first frame with onnxruntime's own message."""
    for kind, actual, expected in (("inputs", session.get_inputs(), spec.inputs),
                                   ("outputs", session.get_outputs(), spec.outputs)):
        names = sorted(v.name for v in actual)
        if names != sorted(t.name for t in expected):
            raise ModelError(
                f"{path}: graph {kind} {', '.join(names)} are not the manifest's "
                f"{', '.join(sorted(t.name for t in expected))} (graph file replaced?)"
            )
        by_name = {v.name: v for v in actual}
        for want in expected:
            got = by_name[want.name]
            shape = list(got.shape)
            fits = len(shape) == len(want.shape) and all(
                not isinstance(w, int) or not isinstance(g, int) or g == w
                for g, w in zip(shape, want.shape, strict=True)
            )
            type_fits = _ORT_TYPES.get(want.dtype, got.type) == got.type
            if not (fits and type_fits):
                raise ModelError(
                    f"{path}: {kind[:-1]} {want.name} is {got.type} {shape}, the manifest says "
                    f"{want.dtype} {list(want.shape)} (graph file replaced?)"
                )
