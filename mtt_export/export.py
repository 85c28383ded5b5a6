"""``mtt-export``: trace MT-Track's tracking steps into three ONNX graphs and a manifest.

Every piece of temporal state is an explicit graph input and output; the runtime owns it. The
export is written to a temporary folder beside the destination and renamed into place only after
every check passed, so a failed export leaves nothing behind.

Exporter: the TorchScript-based ``torch.onnx.export(dynamo=False)``. The step functions are plain
tensor code with no data-dependent control flow, which is exactly what tracing handles; it needs
no extra dependency (the dynamo exporter needs onnxscript), exports in about a second, and with
the two export-friendly rewrites in the model (channel-scaled TAdaConv, shifted-product
correlation) yields graphs of standard ONNX ops only, with BatchNorm folded into the convs.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import onnx
import torch
from torch import nn

from mtt_runtime.atomic_output import staged_folder
from mtt_runtime.constants import TrackingConstants
from mtt_runtime.engines.state_wiring import TAU_RULE, StateWiring
from mtt_runtime.engines.variants import VARIANTS_KEY
from mtt_runtime.errors import MttError
from mtt_runtime.manifest import (
    GRAPH_NAMES,
    MANIFEST_NAME,
    GraphSpec,
    Manifest,
    StateSpec,
    TensorSpec,
    load_manifest,
    sha256_of,
)

from .graph_stats import count_graph
from .model import SEARCH_SIZE, TEMPLATE_SIZE, MTTrack, tracking_constants

OPSET = 17
BATCH = "N"


class ExportError(MttError):
    """The export could not be written or did not pass its checks."""


# ---- the three graphs as modules the tracer can call ----
class TemplateEmbedGraph(nn.Module):
    def __init__(self, model: MTTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, template_crop: torch.Tensor, search_crop: torch.Tensor):
        return self.model.embed_template(template_crop, search_crop)


class TemporalCorrelationGraph(nn.Module):
    def __init__(self, model: MTTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, search_crop, backbone_state1, backbone_state2, template, memory, previous):
        return self.model.correlate(
            search_crop, backbone_state1, backbone_state2, template, memory, previous
        )


class MutualTransformerGraph(nn.Module):
    def __init__(self, model: MTTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, correlation_map, history):
        return self.model.refine(correlation_map, history)


@dataclass(frozen=True)
class GraphPlan:
    name: str
    module: Callable[[MTTrack], nn.Module]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


PLANS = (
    GraphPlan(
        "template_embed", TemplateEmbedGraph, ("template_crop", "search_crop"),
        ("template", "backbone_state1", "backbone_state2", "memory", "previous", "history"),
    ),
    GraphPlan(
        "temporal_correlation", TemporalCorrelationGraph,
        ("search_crop", "backbone_state1", "backbone_state2", "template", "memory", "previous"),
        ("correlation_map", "search_feature", "backbone_state1_next", "backbone_state2_next"),
    ),
    GraphPlan(
        "mutual_transformer", MutualTransformerGraph, ("correlation_map", "history"),
        ("cls", "quality", "loc", "history_next"),
    ),
)


def example_inputs(model: MTTrack, n: int = 1, seed: int = 0) -> dict[str, dict[str, torch.Tensor]]:
    """Inputs of every graph for n targets: random crops, and the states they lead to."""
    gen = torch.Generator().manual_seed(seed)
    template_crop = torch.rand(n, 3, TEMPLATE_SIZE, TEMPLATE_SIZE, generator=gen) * 255
    first = torch.rand(n, 3, SEARCH_SIZE, SEARCH_SIZE, generator=gen) * 255
    search = torch.rand(n, 3, SEARCH_SIZE, SEARCH_SIZE, generator=gen) * 255
    with torch.no_grad():
        t0, s1, s2, memory, previous, history = model.embed_template(template_crop, first)
        corr_map, _, _, _ = model.correlate(search, s1, s2, t0, memory, previous)
    return {
        "template_embed": {"template_crop": template_crop, "search_crop": first},
        "temporal_correlation": {
            "search_crop": search, "backbone_state1": s1, "backbone_state2": s2,
            "template": t0, "memory": memory, "previous": previous,
        },
        "mutual_transformer": {"correlation_map": corr_map, "history": history},
    }


@contextlib.contextmanager
def _export_mode() -> Iterator[None]:
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notices
        yield


def export_graph(model: MTTrack, plan: GraphPlan, inputs: dict[str, torch.Tensor], path: Path):
    module = plan.module(model).eval()
    args = tuple(inputs[name] for name in plan.inputs)
    with _export_mode():
        outputs = module(*args)
        torch.onnx.export(
            module, args, str(path), dynamo=False, opset_version=OPSET,
            input_names=list(plan.inputs), output_names=list(plan.outputs),
            dynamic_axes={name: {0: BATCH} for name in (*plan.inputs, *plan.outputs)},
            do_constant_folding=True,
        )
    # The tracer sometimes declares an output axis as a made-up symbol (e.g. after a
    # transpose); every axis but the batch is static, so write the true sizes into the graph.
    proto = onnx.load(str(path))
    shapes = {**{n: t.shape for n, t in zip(plan.inputs, args, strict=True)},
              **{n: t.shape for n, t in zip(plan.outputs, outputs, strict=True)}}
    for value in (*proto.graph.input, *proto.graph.output):
        dims = value.type.tensor_type.shape.dim
        for axis, size in enumerate(shapes[value.name]):
            dims[axis].Clear()
            if axis == 0:
                dims[axis].dim_param = BATCH
            else:
                dims[axis].dim_value = int(size)
    onnx.save(proto, str(path))


def check_graph(path: Path) -> onnx.ModelProto:
    """Full ONNX check, shapes inferred end to end, standard ops only. Returns the graph."""
    onnx.checker.check_model(str(path), full_check=True)
    graph = onnx.shape_inference.infer_shapes(
        onnx.load(str(path)), strict_mode=True, data_prop=True
    )
    foreign = sorted({f"{n.domain}::{n.op_type}" for n in graph.graph.node
                      if n.domain not in ("", "ai.onnx") or n.op_type.lower().startswith("aten")})
    if foreign:
        raise ExportError(f"{path.name} uses non-standard ops: {', '.join(foreign)}")
    for value in graph.graph.value_info:  # every intermediate: a known rank
        if not value.type.tensor_type.HasField("shape"):
            raise ExportError(f"{path.name}: no shape inferred for {value.name}")
    for value in graph.graph.output:  # every output: static but for the batch axis
        dims = value.type.tensor_type.shape.dim
        if not value.type.tensor_type.HasField("shape") or not dims:
            raise ExportError(f"{path.name}: no shape inferred for output {value.name}")
        if any(not d.HasField("dim_value") for d in dims[1:]):
            raise ExportError(f"{path.name}: output {value.name} has a dynamic non-batch axis")
    return graph


def _tensor_specs(graph: onnx.ModelProto, values) -> tuple[TensorSpec, ...]:
    specs = []
    for v in values:
        dims = v.type.tensor_type.shape.dim
        shape = tuple(d.dim_param if d.dim_param else int(d.dim_value) for d in dims)
        dtype = onnx.helper.tensor_dtype_to_np_dtype(v.type.tensor_type.elem_type).name
        specs.append(TensorSpec(v.name, shape, dtype))
    return tuple(specs)


def _package_version() -> str:
    try:
        return version("mtt")
    except PackageNotFoundError:
        return "unknown"


def backbone_states(shape_of: Callable[[str], tuple[int | str, ...]]) -> tuple[StateSpec, ...]:
    """The two TAdaConv descriptor states both networks share: made by the template graph,
    read and advanced by the temporal-correlation graph."""
    embed, corr = GRAPH_NAMES[:2]
    return tuple(
        StateSpec(f"backbone_state{i}", "backbone", shape_of(f"backbone_state{i}"), "float32",
                  f"{embed}:backbone_state{i}", f"{corr}:backbone_state{i}",
                  f"{corr}:backbone_state{i}_next")
        for i in (1, 2)
    )


def crop_inputs() -> dict[str, str]:
    """Where the runtime's crops go, the same in both networks' graphs."""
    embed, corr = GRAPH_NAMES[:2]
    return {"template_crop": f"{embed}:template_crop", "first_search_crop": f"{embed}:search_crop",
            "search_crop": f"{corr}:search_crop"}


def state_wiring(shape_of: Callable[[str], tuple[int | str, ...]]) -> StateWiring:
    """MT-Track's state and bindings; ``shape_of`` gives a template-graph output's shape."""
    embed, corr, refine = GRAPH_NAMES
    state = (
        *backbone_states(shape_of),
        StateSpec("template", "template", shape_of("template"), "float32",
                  f"{embed}:template", f"{corr}:template", None),
        StateSpec("memory", "memory", shape_of("memory"), "float32",
                  f"{embed}:memory", f"{corr}:memory", TAU_RULE),
        StateSpec("previous", "previous", shape_of("previous"), "float32",
                  f"{embed}:previous", f"{corr}:previous", TAU_RULE),
        StateSpec("history", "history", shape_of("history"), "float32",
                  f"{embed}:history", f"{refine}:history", f"{refine}:history_next"),
    )
    return StateWiring(
        state=state,
        feeds={
            f"{corr}:correlation_map": f"{refine}:correlation_map",
            f"{corr}:search_feature": "runtime:roi",
        },
        runtime_inputs=crop_inputs(),
        runtime_outputs={
            "search_feature": f"{corr}:search_feature",
            "cls": f"{refine}:cls",
            "quality": f"{refine}:quality",
            "loc": f"{refine}:loc",
        },
    )


def assemble_manifest(
    folder: Path, wiring_of: Callable[[Callable[[str], tuple[int | str, ...]]], StateWiring],
    constants: TrackingConstants, model_config: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> Manifest:
    """The manifest of the three graphs in ``folder``: their tensors, hashes and counts, the
    state ``wiring_of`` gives for the template graph's output shapes, and the producer."""
    graphs: dict[str, GraphSpec] = {}
    for name in GRAPH_NAMES:
        path = folder / f"{name}.onnx"
        proto = onnx.load(str(path))
        stats = count_graph(proto, batch=1)
        graphs[name] = GraphSpec(
            file=path.name,
            sha256=sha256_of(path),
            inputs=_tensor_specs(proto, proto.graph.input),
            outputs=_tensor_specs(proto, proto.graph.output),
            macs=stats.macs,
            params=stats.params,
        )
    wiring = wiring_of(lambda name: graphs[GRAPH_NAMES[0]].output(name).shape)
    return Manifest(
        graphs=graphs,
        state=wiring.state,
        feeds=dict(wiring.feeds),
        runtime_inputs=dict(wiring.runtime_inputs),
        runtime_outputs=dict(wiring.runtime_outputs),
        constants=constants,
        model_config=model_config,
        producer={
            "name": "mtt_export",
            "version": _package_version(),
            "torch": torch.__version__,
            "onnx": onnx.__version__,
            "exporter": "torch.onnx.export (TorchScript-based, dynamo=False)",
            "opset": OPSET,
        },
        extra=dict(extra or {}),
    )


def build_manifest(model: MTTrack, folder: Path, **constant_overrides: float) -> Manifest:
    return assemble_manifest(folder, state_wiring, tracking_constants(model, **constant_overrides),
                             model.config.to_dict())


def foreign_files(folder: Path) -> list[str]:
    """The names in ``folder`` that no export wrote: all of them unless it holds an export's
    manifest, else those that are neither the manifest nor a graph it lists (fp32 or a
    variant's)."""
    names = sorted(p.name for p in folder.iterdir())
    try:
        manifest = load_manifest(folder, check_hashes=False)
    except MttError:
        return names
    ours = {MANIFEST_NAME, *(g.file for g in manifest.graphs.values())}
    variants = manifest.extra.get(VARIANTS_KEY)
    for info in (variants.values() if isinstance(variants, dict) else ()):
        graphs = info.get("graphs") if isinstance(info, dict) else None
        for entry in (graphs.values() if isinstance(graphs, dict) else ()):
            if isinstance(entry, dict) and isinstance(entry.get("file"), str):
                ours.add(entry["file"])
    return [n for n in names if n not in ours or not (folder / n).is_file()]


def _shown(names: Sequence[str], limit: int = 3) -> str:
    more = len(names) - limit
    return ", ".join(names[:limit]) + (f" and {more} more" if more > 0 else "")


def prepare_destination(out: Path, force: bool, inputs: Sequence[Path] = ()) -> None:
    """Refuse a destination the export must not replace, before any work: one that is or holds
    one of ``inputs`` (the checkpoint, the calibration data) or the current folder, a
    non-empty one unless forced, and even forced one holding files no export wrote; fail early
    if its parent is unwritable."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"output exists and is not a folder: {out}")
    resolved = out.resolve()
    if resolved == Path.cwd().resolve() or resolved in Path.cwd().resolve().parents:
        raise ExportError(f"output folder {out} is the current folder or holds it; name a new "
                          "folder for the export")
    for path in inputs:
        held = Path(path).resolve()
        if held == resolved or resolved in held.parents:
            raise ExportError(f"output folder {out} holds the input {path}: the export would "
                              "replace it; name another folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ExportError(f"output folder is not empty: {out} (use --force to replace it)")
        foreign = foreign_files(out)
        if foreign:
            raise ExportError(f"output folder {out} holds files no export wrote "
                              f"({_shown(foreign)}): --force replaces only an earlier export; "
                              "name another folder")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise ExportError(f"parent folder does not exist: {parent}")
    if not os.access(parent, os.W_OK):
        raise ExportError(f"cannot write to {parent}")


def export_model(
    model: MTTrack,
    out: str | Path,
    force: bool = False,
    verify: Callable[[MTTrack, Path], object] | None = None,
    progress: Callable[[str], None] = lambda _: None,
    constants: dict[str, float] | None = None,
) -> Manifest:
    """Write the three graphs and the manifest into ``out``; ``verify`` runs before the rename.

    ``constants`` overrides tracking constants in the manifest (the names in
    ``mtt_runtime.constants.TUNABLE_CONSTANTS``)."""
    model = model.eval()
    return write_export(out, force, lambda tmp: write_graphs(
        model, tmp, PLANS, example_inputs(model, n=1),
        lambda folder: build_manifest(model, folder, **(constants or {})), verify, progress))


def write_export(out: str | Path, force: bool, write: Callable[[Path], Manifest]) -> Manifest:
    """Run ``write`` on a staging folder beside ``out`` that replaces ``out`` only when it
    returns: a failure anywhere (verification included) leaves ``out`` as it was."""
    out = Path(out)
    prepare_destination(out, force)
    try:
        with staged_folder(out) as tmp:
            return write(tmp)
    except OSError as exc:
        raise ExportError(f"{out}: cannot write ({exc.strerror or exc})") from None


def write_graphs(model: nn.Module, tmp: Path, plans: Sequence[GraphPlan],
                 inputs: dict[str, tuple], build: Callable[[Path], Manifest],
                 verify: Callable[[Any, Path], object] | None,
                 progress: Callable[[str], None]) -> Manifest:
    """Trace and check each planned graph into ``tmp``, write the manifest ``build`` makes of
    them, then run ``verify`` on the folder (all before anything is renamed into place)."""
    for plan in plans:
        progress(f"tracing {plan.name}")
        path = tmp / f"{plan.name}.onnx"
        export_graph(model, plan, inputs[plan.name], path)
        check_graph(path)
    manifest = build(tmp)
    (tmp / MANIFEST_NAME).write_text(manifest.to_json())
    if verify is not None:
        progress("verifying against PyTorch")
        verify(model, tmp)
    return manifest
