"""The three graphs in OpenVINO's CPU runtime: the ``Engine`` for bf16 (and int8 graphs).

OpenVINO reads the exported ONNX graphs directly; the manifest's bindings name every tensor, as
for ``OnnxEngine``. Precision is OpenVINO's inference precision hint: ``bf16`` where the CPU
computes bf16 natively, else f32 with a note in ``notes``; fp32 and int8 pin f32 (OpenVINO's
own default on a CPU with AMX is bf16, which would silently change the fp32 figures; in the int8
graphs the hint covers what stays unquantized, the heads among it).

Compiled models are shared; inference requests are not thread-safe, so each thread has its own.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from .bindings import resolve_bindings
from .engine import Correlation, Heads, StateBatch
from .errors import ModelError
from .geometry import roi_windows
from .manifest import GRAPH_NAMES, Manifest, load_manifest
from .precision import bf16_fallback_reason, check_precision, cpu_flags, import_openvino
from .threads import check_threads
from .variants import fp32_graph_files, variant_graph_files

DEVICE = "CPU"


class OpenVinoEngine:
    """The ``Engine`` interface on OpenVINO compiled models of the exported graphs."""

    def __init__(
        self, model_dir: str | Path, precision: str = "bf16", threads: int = 0,
        manifest: Manifest | None = None,
    ) -> None:
        """``threads``: OpenVINO's inference threads (0: OpenVINO chooses); ``precision``:
        fp32 | bf16 (the fp32 graphs) | int8 (the folder's int8 graphs)."""
        check_precision(precision)
        check_threads(threads)
        ov = import_openvino(precision)
        self.model_dir = Path(model_dir)
        self.manifest = manifest or load_manifest(self.model_dir)
        self.constants = self.manifest.constants
        self.precision = precision
        self.notes: list[str] = []
        files = (variant_graph_files(self.model_dir, self.manifest, "int8")
                 if precision == "int8" else fp32_graph_files(self.model_dir, self.manifest))
        core = ov.Core()
        hint = "f32"
        if precision == "bf16":
            capabilities = core.get_property(DEVICE, "OPTIMIZATION_CAPABILITIES")
            reason = bf16_fallback_reason(cpu_flags(), capabilities)
            if reason is None:
                hint = "bf16"
            else:
                self.notes.append(f"bf16 is not native here ({reason}): running f32 instead")
        # One stream, latency first: the tracker runs one request at a time per thread.
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": hint,
                                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": "1"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = threads
        self.inference_precision = hint
        self.threads = threads
        self._compiled = {}
        for name in GRAPH_NAMES:
            try:
                self._compiled[name] = core.compile_model(str(files[name]), DEVICE, config)
            except Exception as exc:  # OpenVINO raises RuntimeError and its own types
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc)
                raise ModelError(f"OpenVINO cannot load {files[name]}: {first}") from None
        b = resolve_bindings(self.manifest)
        self._bindings = b
        self._outputs = {
            "template_embed": [self._compiled["template_embed"].output(n)
                               for n in b.embed_outputs],
            "temporal_correlation": [self._compiled["temporal_correlation"].output(n)
                                     for n in b.corr_outputs],
            "mutual_transformer": [self._compiled["mutual_transformer"].output(n)
                                   for n in b.refine_outputs],
        }
        self._local = threading.local()

    def _run(self, graph: str, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        requests = getattr(self._local, "requests", None)
        if requests is None:
            requests = self._local.requests = {
                name: c.create_infer_request() for name, c in self._compiled.items()
            }
        result = requests[graph].infer(
            {k: np.ascontiguousarray(v, np.float32) for k, v in feeds.items()})
        # infer() copies the outputs out of the request's buffers: the state may be kept.
        return [result[port] for port in self._outputs[graph]]

    def embed(self, template_crops: np.ndarray, search_crops: np.ndarray) -> StateBatch:
        b = self._bindings
        out = self._run("template_embed",
                        dict(zip(b.embed_inputs, (template_crops, search_crops), strict=True)))
        k = b.n_backbone
        return StateBatch(tuple(out[:k]), out[k], out[k + 1], out[k + 2], out[k + 3])

    def correlate(self, search_crops: np.ndarray, state: StateBatch) -> Correlation:
        b = self._bindings
        values = (*state.backbone, state.template, state.memory, state.previous)
        feeds = dict(zip(b.corr_state_inputs, values, strict=True))
        feeds[b.corr_search] = search_crops
        out = self._run("temporal_correlation", feeds)
        return Correlation(out[0], out[1], tuple(out[2:]))

    def refine(self, corr_map: np.ndarray, history: np.ndarray) -> Heads:
        b = self._bindings
        cls, quality, loc, history = self._run(
            "mutual_transformer", dict(zip(b.refine_inputs, (corr_map, history), strict=True)))
        return Heads(cls, quality, loc, history)

    def roi(self, feature: np.ndarray, centers: np.ndarray) -> np.ndarray:
        return roi_windows(feature, centers, self.constants)
