"""Run an export's graphs by slot name, tensors by the names the manifest gives them.

The smallest piece of a manifest-driven engine: ``run("temporal_correlation", feeds)`` returns
every output of that graph as a dict. It knows nothing of roles or of which network it runs, so
it serves any export (MT-Track's or TCTrack's); ``engine.OnnxEngine`` adds MT-Track's wiring.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

from .engine import SessionConfig
from .errors import ModelError
from .manifest import GRAPH_NAMES, Manifest, load_manifest


class GraphRunner:
    def __init__(self, model_dir: str | Path, session: SessionConfig | None = None,
                 manifest: Manifest | None = None) -> None:
        self.model_dir = Path(model_dir)
        self.manifest = manifest or load_manifest(self.model_dir)
        config = session or SessionConfig()
        opts = config.session_options()
        self.sessions: dict[str, ort.InferenceSession] = {}
        self.outputs: dict[str, list[str]] = {}
        for name in GRAPH_NAMES:
            spec = self.manifest.graphs[name]
            path = self.model_dir / spec.file
            try:
                self.sessions[name] = ort.InferenceSession(
                    str(path), sess_options=opts, providers=list(config.providers)
                )
            except Exception as exc:  # onnxruntime raises its own exception types
                raise ModelError(f"onnxruntime cannot load {path}: {exc}") from None
            self.outputs[name] = [t.name for t in spec.outputs]

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Every output of ``graph`` for these inputs (float32 arrays with a batch axis)."""
        values = self.sessions[graph].run(self.outputs[graph], feeds)
        return dict(zip(self.outputs[graph], values, strict=True))
