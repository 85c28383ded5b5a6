"""The three graphs in OpenVINO's CPU runtime: the ``Engine`` for bf16 (and int8 graphs).

OpenVINO reads the exported ONNX graphs directly; the manifest names every tensor, as for
``OnnxEngine``. Precision is OpenVINO's inference precision hint: ``bf16`` where the CPU
computes bf16 natively, else f32 with a note in ``notes``; fp32 and int8 pin f32 (OpenVINO's
own default on a CPU with AMX is bf16, which would silently change the fp32 figures; in the int8
graphs the hint covers what stays unquantized, the heads among it).

Each graph is compiled for a static batch size, on first use of that size (static shapes ran
both per-frame graphs about 20 % faster than the graphs' dynamic batch axis here). Compiled
models are shared; inference requests are not thread-safe, so each thread has its own.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ModelError
from ..manifest import GRAPH_NAMES, Manifest
from ..memory import roi_windows
from .cpu_features import cpu_flags
from .precision import bf16_fallback_reason, check_precision, import_openvino
from .protocol import model_parts
from .threads import check_threads
from .variants import fp32_graph_files, variant_graph_files

DEVICE = "CPU"


def bf16_note(core: Any = None) -> str | None:
    """The note to show when bf16 would run as f32 here (None: bf16 is native)."""
    if core is None:
        core = import_openvino("bf16").Core()
    reason = bf16_fallback_reason(cpu_flags(),
                                  core.get_property(DEVICE, "OPTIMIZATION_CAPABILITIES"))
    return None if reason is None else f"bf16 is not native here ({reason}): running f32 instead"


class OpenVinoEngine:
    """The ``Engine`` interface on OpenVINO compiled models of the exported graphs."""

    def __init__(
        self, model_dir: str | Path, precision: str = "bf16", threads: int = 0,
        manifest: Manifest | None = None,
    ) -> None:
        """``threads``: OpenVINO's inference threads (0: OpenVINO chooses); ``precision``:
        fp32 | bf16 (the fp32 graphs) | int8 (the folder's int8 graphs)."""
        check_precision(precision, auto=False)
        check_threads(threads)
        ov = import_openvino(precision)
        self.model_dir = Path(model_dir)
        parts = model_parts(self.model_dir, manifest)
        self.manifest, self.constants = parts.manifest, parts.constants
        self.wiring, self.rules = parts.wiring, parts.rules
        self.precision = precision
        self.notes: list[str] = []
        files = (variant_graph_files(self.model_dir, self.manifest, "int8")
                 if precision == "int8" else fp32_graph_files(self.model_dir, self.manifest))
        core = ov.Core()
        hint = "f32"
        if precision == "bf16":
            note = bf16_note(core)
            if note is None:
                hint = "bf16"
            else:
                self.notes.append(note)
        # One stream, latency first: the tracker runs one request at a time per thread.
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": hint,
                                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": "1"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = threads
        self.inference_precision = hint
        self.threads = threads
        self._core, self._config, self._files = core, config, files
        self._output_names = {g: [t.name for t in self.manifest.graphs[g].outputs]
                              for g in GRAPH_NAMES}
        self._compiled: dict[tuple[str, int], tuple[Any, list[Any]]] = {}
        self._lock = threading.Lock()
        self._local = threading.local()
        for name in GRAPH_NAMES:  # a bad graph fails now, and one target is the common case
            self._compiled_for(name, 1)

    def _compiled_for(self, graph: str, n: int) -> tuple[Any, list[Any]]:
        """The graph compiled for batch ``n`` and its output ports, compiled on first use."""
        key = (graph, n)
        with self._lock:
            if key not in self._compiled:
                path = self._files[graph]
                try:
                    model = self._core.read_model(str(path))
                    model.reshape({i.get_any_name(): [n, *i.get_partial_shape()[1:]]
                                   for i in model.inputs})
                    compiled = self._core.compile_model(model, DEVICE, self._config)
                except Exception as exc:  # OpenVINO raises RuntimeError and its own types
                    text = str(exc).strip()
                    first = text.splitlines()[0] if text else type(exc).__name__
                    raise ModelError(f"OpenVINO cannot load {path}: {first}") from None
                ports = [compiled.output(name) for name in self._output_names[graph]]
                self._compiled[key] = (compiled, ports)
            return self._compiled[key]

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        n = len(next(iter(feeds.values())))
        requests = getattr(self._local, "requests", None)
        if requests is None:
            requests = self._local.requests = {}
        entry = requests.get((graph, n))
        if entry is None:
            compiled, ports = self._compiled_for(graph, n)
            entry = requests[(graph, n)] = (compiled.create_infer_request(), ports)
        request, ports = entry
        result = request.infer({k: np.ascontiguousarray(v, np.float32) for k, v in feeds.items()})
        # infer() copies the outputs out of the request's buffers: the state may be kept.
        return {name: result[port]
                for name, port in zip(self._output_names[graph], ports, strict=True)}

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        return roi_windows(feature, centers, self.constants)
