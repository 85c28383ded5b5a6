"""Which tensors go into each graph, and what each state becomes: read from the manifest alone.

A state's ``init`` binding names the template graph's output that makes it, ``input`` the graph
input that reads it, ``next`` the output that replaces it after the frame (``None``: constant;
``"runtime:..."``: the runtime's own rule, such as MT-Track's tau rule, left to the caller).
``feeds`` carry tensors from one graph to the next within a frame, ``runtime_inputs`` name where
the crops go. Nothing here knows a role or a network, so any export's state moves the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelError
from .manifest import GRAPH_NAMES, Manifest, split_binding

State = dict[str, np.ndarray]  # state name -> array with a batch axis


@dataclass(frozen=True)
class StateWiring:
    manifest: Manifest

    def __post_init__(self) -> None:
        embed = GRAPH_NAMES[0]
        for s in self.manifest.state:
            if split_binding(s.init)[0] != embed:
                raise ModelError(f"state {s.name} is made by {s.init}, not by {embed}")
            if split_binding(s.input)[0] not in GRAPH_NAMES[1:]:
                raise ModelError(f"state {s.name} is read by {s.input}, not by a per-frame graph")

    def runtime_owned(self) -> list[str]:
        """States the runtime advances itself (``next`` is ``runtime:...``)."""
        return [s.name for s in self.manifest.state
                if s.next is not None and s.next.startswith("runtime:")]

    def embed_feeds(self, template_crops: np.ndarray, search_crops: np.ndarray) -> State:
        ri = self.manifest.runtime_inputs
        return {split_binding(ri["template_crop"])[1]: template_crops,
                split_binding(ri["first_search_crop"])[1]: search_crops}

    def initial(self, embed_outputs: dict[str, np.ndarray]) -> State:
        return {s.name: embed_outputs[split_binding(s.init)[1]] for s in self.manifest.state}

    def feeds(self, graph: str, state: State, earlier: dict[str, dict[str, np.ndarray]],
              search_crops: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Inputs of ``graph``: its states, what earlier graphs of the frame feed it, and the
        search crops where the manifest sends them. ``earlier``: graph -> its outputs."""
        out: dict[str, np.ndarray] = {}
        for s in self.manifest.state:
            g, tensor = split_binding(s.input)
            if g == graph:
                out[tensor] = state[s.name]
        for src, dst in self.manifest.feeds.items():
            g, tensor = split_binding(dst)
            src_graph, src_tensor = split_binding(src)
            if g == graph and src_graph in earlier:
                out[tensor] = earlier[src_graph][src_tensor]
        g, tensor = split_binding(self.manifest.runtime_inputs["search_crop"])
        if g == graph and search_crops is not None:
            out[tensor] = search_crops
        return out

    def advance(self, state: State, outputs: dict[str, dict[str, np.ndarray]]) -> State:
        """Every graph-advanced state replaced by its ``next`` output; constants and
        runtime-owned states are carried over for the caller."""
        new = dict(state)
        for s in self.manifest.state:
            if s.next is None or s.next.startswith("runtime:"):
                continue
            g, tensor = split_binding(s.next)
            new[s.name] = outputs[g][tensor]
        return new

    def output(self, role: str, outputs: dict[str, dict[str, np.ndarray]]) -> np.ndarray:
        """A runtime output (``cls``, ``quality``, ``loc``, ``search_feature``) of this frame."""
        g, tensor = split_binding(self.manifest.runtime_outputs[role])
        return outputs[g][tensor]
