"""Which tensors go into each graph, and what each state becomes: read from the manifest alone.

A state's ``init`` binding names the template graph's output that makes it, ``input`` the graph
input that reads it, ``next`` the output that replaces it after the frame (``None``: constant;
``"runtime:..."``: the runtime's own rule, such as MT-Track's tau rule, applied by the tracker).
``feeds`` carry tensors from one graph to the next within a frame, ``runtime_inputs`` name where
the crops go. Nothing here knows a network, so any export's state moves the same way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from ..manifest import GRAPH_NAMES, RUNTIME_INPUTS, Manifest, StateSpec, split_binding

State = dict[str, np.ndarray]  # state name -> array (with a batch axis in a batch)
Outputs = dict[str, dict[str, np.ndarray]]  # graph -> its outputs of this frame
RUNTIME = "runtime"
TAU_RULE = "runtime:tau_rule"
# The rules the tracker knows for runtime-owned states.
RUNTIME_RULES = (TAU_RULE,)


@dataclass(frozen=True)
class StateWiring:
    """The state, feed and runtime bindings of an export, checked and indexed per graph."""

    state: tuple[StateSpec, ...]
    feeds: Mapping[str, str]
    runtime_inputs: Mapping[str, str]
    runtime_outputs: Mapping[str, str]
    # Filled in __post_init__: per graph, (state name, input tensor), (source graph, source
    # tensor, input tensor) and the search crop's input tensor, so a frame only walks lists.
    _state_inputs: dict[str, list[tuple[str, str]]] = field(init=False, repr=False)
    _graph_feeds: dict[str, list[tuple[str, str, str]]] = field(init=False, repr=False)
    _next: list[tuple[str, str, str]] = field(init=False, repr=False)
    _search: tuple[str, str] = field(init=False, repr=False)  # graph, input of the search crop
    _outputs: dict[str, tuple[str, str]] = field(init=False, repr=False)  # role -> graph, tensor

    @classmethod
    def of(cls, manifest: Manifest) -> StateWiring:
        return cls(manifest.state, manifest.feeds, manifest.runtime_inputs,
                   manifest.runtime_outputs)

    def __post_init__(self) -> None:
        embed = GRAPH_NAMES[0]
        missing = [r for r in RUNTIME_INPUTS if r not in self.runtime_inputs]
        if missing:
            raise ModelError(f"manifest runtime_inputs lacks {', '.join(missing)}")
        for role in ("cls", "quality", "loc"):
            if role not in self.runtime_outputs:
                raise ModelError(f"manifest runtime_outputs lacks {role}")
        if len({s.name for s in self.state}) != len(self.state) or not self.state:
            raise ModelError("manifest state names must be present and distinct")
        state_inputs: dict[str, list[tuple[str, str]]] = {g: [] for g in GRAPH_NAMES}
        advanced: list[tuple[str, str, str]] = []
        for s in self.state:
            if split_binding(s.init)[0] != embed:
                raise ModelError(f"state {s.name} is made by {s.init}, not by {embed}")
            graph, tensor = split_binding(s.input)
            if graph not in GRAPH_NAMES[1:]:
                raise ModelError(f"state {s.name} is read by {s.input}, not by a per-frame graph")
            state_inputs[graph].append((s.name, tensor))
            if s.next is None:
                continue
            if s.next.startswith(f"{RUNTIME}:"):
                if s.next not in RUNTIME_RULES:
                    raise ModelError(f"state {s.name} is advanced by {s.next}, a rule this "
                                     "runtime does not know (upgrade mtt)")
                continue
            next_graph, next_tensor = split_binding(s.next)
            if next_graph not in GRAPH_NAMES[1:]:
                raise ModelError(f"state {s.name} is advanced by {s.next}, not a per-frame graph")
            advanced.append((s.name, next_graph, next_tensor))
        graph_feeds: dict[str, list[tuple[str, str, str]]] = {g: [] for g in GRAPH_NAMES}
        for src, dst in self.feeds.items():
            dst_graph, dst_tensor = split_binding(dst)
            if dst_graph in graph_feeds:
                src_graph, src_tensor = split_binding(src)
                graph_feeds[dst_graph].append((src_graph, src_tensor, dst_tensor))
        object.__setattr__(self, "_state_inputs", state_inputs)
        object.__setattr__(self, "_graph_feeds", graph_feeds)
        object.__setattr__(self, "_next", advanced)
        object.__setattr__(self, "_search", split_binding(self.runtime_inputs["search_crop"]))
        object.__setattr__(self, "_outputs", {role: split_binding(b)
                                              for role, b in self.runtime_outputs.items()})

    # ---- what the tracker asks ----
    def role(self, role: str) -> list[str]:
        """Names of the states of a role, in manifest order."""
        return [s.name for s in self.state if s.role == role]

    def runtime_owned(self, rule: str | None = None) -> list[str]:
        """States the runtime advances itself (``next`` is ``runtime:...``, or ``rule``)."""
        return [s.name for s in self.state if s.next is not None and
                (s.next == rule if rule else s.next.startswith(f"{RUNTIME}:"))]

    def per_target_shapes(self) -> dict[str, tuple[int, ...]]:
        """Each state's shape without the batch axis (every other axis is static)."""
        return {s.name: tuple(int(d) for d in s.shape[1:]) for s in self.state}

    # ---- one frame ----
    def embed_feeds(self, template_crops: np.ndarray, search_crops: np.ndarray
                    ) -> dict[str, np.ndarray]:
        ri = self.runtime_inputs
        return {split_binding(ri["template_crop"])[1]: template_crops,
                split_binding(ri["first_search_crop"])[1]: search_crops}

    def initial(self, embed_outputs: dict[str, np.ndarray]) -> State:
        return {s.name: embed_outputs[split_binding(s.init)[1]] for s in self.state}

    def feeds_for(self, graph: str, state: State, earlier: Outputs,
                  search_crops: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Inputs of ``graph``: its states, what earlier graphs of the frame feed it, and the
        search crops where the manifest sends them."""
        out = {tensor: state[name] for name, tensor in self._state_inputs[graph]}
        for src_graph, src_tensor, dst_tensor in self._graph_feeds[graph]:
            if src_graph in earlier:
                out[dst_tensor] = earlier[src_graph][src_tensor]
        g, tensor = self._search
        if g == graph and search_crops is not None:
            out[tensor] = search_crops
        return out

    def advance(self, state: State, outputs: Outputs) -> State:
        """Every graph-advanced state replaced by its ``next`` output; constants and
        runtime-owned states are carried over for the caller."""
        new = dict(state)
        for name, graph, tensor in self._next:
            new[name] = outputs[graph][tensor]
        return new

    def output(self, role: str, outputs: Outputs) -> np.ndarray:
        """A runtime output (``cls``, ``quality``, ``loc``, ``search_feature``) of this frame."""
        g, tensor = self._outputs[role]
        return outputs[g][tensor]
