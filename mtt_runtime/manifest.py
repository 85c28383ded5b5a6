"""``manifest.json``: the contract between the exporter and the runtime.

The exporter builds a :class:`Manifest` and writes it; the runtime reads it back, checks the format
version and every graph's SHA-256, and takes from it each tensor name, shape and constant. One
module holds the schema for both sides, so they cannot drift apart.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .constants import TrackingConstants
from .errors import ModelError

MANIFEST_NAME = "manifest.json"
FORMAT_NAME = "mtt-model"
FORMAT_VERSION = 1

# The three graphs, in the order one frame runs them.
GRAPH_NAMES = ("template_embed", "temporal_correlation", "mutual_transformer")
# Roles of the state tensors. The runtime owns each one; "backbone" may occur several times
# (one per TAdaConv layer, in order).
STATE_ROLES = ("backbone", "template", "memory", "previous", "history")
# What the runtime itself puts into, or takes out of, the graphs (besides state).
RUNTIME_INPUTS = ("template_crop", "first_search_crop", "search_crop")
RUNTIME_OUTPUTS = ("search_feature", "cls", "quality", "loc")


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output. A string dimension (``"N"``) is dynamic: the target count."""

    name: str
    shape: tuple[int | str, ...]
    dtype: str = "float32"

    def per_target_shape(self) -> tuple[int, ...]:
        """The shape without the leading batch axis (all other dims are static)."""
        return tuple(int(d) for d in self.shape[1:])


@dataclass(frozen=True)
class GraphSpec:
    file: str
    sha256: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    macs: int  # multiply-accumulates for one target, counted from the graph
    params: int

    def input(self, name: str) -> TensorSpec:
        return _by_name(self.inputs, name, self.file)

    def output(self, name: str) -> TensorSpec:
        return _by_name(self.outputs, name, self.file)


@dataclass(frozen=True)
class StateSpec:
    """A state tensor: which graph output creates it, which input reads it, what advances it.

    Bindings are ``"graph:tensor"``; ``next`` is ``"runtime:tau_rule"`` for the memory and
    ``T_prev``, which the runtime updates itself, and ``None`` for a constant (``T_0``).
    """

    name: str
    role: str
    shape: tuple[int | str, ...]
    dtype: str
    init: str
    input: str
    next: str | None


@dataclass(frozen=True)
class Manifest:
    graphs: dict[str, GraphSpec]
    state: tuple[StateSpec, ...]
    # "graph:output" -> "graph:input" for tensors that pass between graphs within one frame.
    feeds: dict[str, str]
    runtime_inputs: dict[str, str]  # role -> "graph:input"
    runtime_outputs: dict[str, str]  # role -> "graph:output"
    constants: TrackingConstants
    model_config: dict[str, Any]
    producer: dict[str, Any]
    format: str = FORMAT_NAME
    format_version: int = FORMAT_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    # ---- lookups the runtime uses ----
    def states(self, role: str) -> list[StateSpec]:
        return [s for s in self.state if s.role == role]

    def total_macs(self) -> int:
        """MACs of one tracking step for one target (the two per-frame graphs)."""
        return sum(self.graphs[g].macs for g in GRAPH_NAMES[1:])

    # ---- (de)serialisation ----
    def to_json(self) -> str:
        d = {
            "format": self.format,
            "format_version": self.format_version,
            "producer": self.producer,
            "model_config": self.model_config,
            "constants": self.constants.to_dict(),
            "graphs": {k: asdict(v) for k, v in self.graphs.items()},
            "state": [asdict(s) for s in self.state],
            "feeds": self.feeds,
            "runtime_inputs": self.runtime_inputs,
            "runtime_outputs": self.runtime_outputs,
            **self.extra,
        }
        return json.dumps(d, indent=2) + "\n"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Manifest:
        graphs = {
            name: GraphSpec(
                file=g["file"],
                sha256=g["sha256"],
                inputs=tuple(_tensor(t) for t in g["inputs"]),
                outputs=tuple(_tensor(t) for t in g["outputs"]),
                macs=int(g["macs"]),
                params=int(g["params"]),
            )
            for name, g in d["graphs"].items()
        }
        state = tuple(
            StateSpec(
                name=s["name"],
                role=s["role"],
                shape=tuple(s["shape"]),
                dtype=s["dtype"],
                init=s["init"],
                input=s["input"],
                next=s["next"],
            )
            for s in d["state"]
        )
        known = {
            "format", "format_version", "producer", "model_config", "constants", "graphs",
            "state", "feeds", "runtime_inputs", "runtime_outputs",
        }
        return cls(
            graphs=graphs,
            state=state,
            feeds=dict(d["feeds"]),
            runtime_inputs=dict(d["runtime_inputs"]),
            runtime_outputs=dict(d["runtime_outputs"]),
            constants=TrackingConstants.from_dict(d["constants"]),
            model_config=dict(d.get("model_config", {})),
            producer=dict(d.get("producer", {})),
            format=d["format"],
            format_version=int(d["format_version"]),
            extra={k: v for k, v in d.items() if k not in known},
        )


def _tensor(t: dict[str, Any]) -> TensorSpec:
    return TensorSpec(name=t["name"], shape=tuple(t["shape"]), dtype=t.get("dtype", "float32"))


def _by_name(specs: tuple[TensorSpec, ...], name: str, where: str) -> TensorSpec:
    for spec in specs:
        if spec.name == name:
            return spec
    raise KeyError(f"{where} has no tensor named {name!r}")


def split_binding(binding: str) -> tuple[str, str]:
    graph, _, tensor = binding.partition(":")
    return graph, tensor


def graphs_digest(manifest: Manifest, *extra: str) -> str:
    """A short digest of the manifest's graph hashes (and of ``extra`` texts): which model a
    target state or a cached measurement belongs to."""
    parts = [manifest.graphs[name].sha256 for name in GRAPH_NAMES]
    return hashlib.sha256("|".join([*parts, *extra]).encode()).hexdigest()[:16]


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_manifest(model_dir: str | Path, check_hashes: bool = True) -> Manifest:
    """Read and validate ``model_dir/manifest.json``; raise ModelError with one line if bad."""
    model_dir = Path(model_dir)
    path = model_dir / MANIFEST_NAME
    if not model_dir.is_dir():
        raise ModelError(f"model folder not found: {model_dir}")
    if not path.is_file():
        raise ModelError(
            f"no {MANIFEST_NAME} in {model_dir}: not an exported model (make one with mtt-export)"
        )
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"cannot read {path}: {exc}") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT_NAME:
        raise ModelError(f"{path} is not an mtt model manifest")
    version = raw.get("format_version")
    if not isinstance(version, int):
        raise ModelError(f"{path} has no format_version")
    if version > FORMAT_VERSION:
        raise ModelError(
            f"{path} is format version {version}, newer than this runtime reads "
            f"({FORMAT_VERSION}): upgrade mtt"
        )
    try:
        manifest = Manifest.from_dict(raw)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{path} is malformed: {exc!r}") from None
    missing = [g for g in GRAPH_NAMES if g not in manifest.graphs]
    if missing:
        raise ModelError(f"{path} lacks graphs: {', '.join(missing)}")
    if check_hashes:
        for name in GRAPH_NAMES:
            spec = manifest.graphs[name]
            graph_path = model_dir / spec.file
            if not graph_path.is_file():
                raise ModelError(f"graph file missing: {graph_path}")
            if sha256_of(graph_path) != spec.sha256:
                raise ModelError(
                    f"{graph_path} does not match the SHA-256 in the manifest "
                    "(changed or corrupted since export)"
                )
    return manifest
