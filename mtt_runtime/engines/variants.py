"""Graph variants in a model folder: the int8 graphs beside the fp32 ones.

The manifest lists them under a top-level ``"variants"`` key, which a manifest without variants
simply lacks (and which runtimes that predate it keep as an unknown key)::

    "variants": {"int8": {"graphs": {"template_embed": {"file": "template_embed.int8.onnx",
                                                          "sha256": "..."}, ...},
                          "method": "...", "calibration": {...}, "fp32_nodes": {...}}}

A variant has the fp32 graphs' inputs and outputs, so the manifest's bindings hold for it too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ModelError
from ..manifest import GRAPH_NAMES, Manifest, sha256_of

VARIANTS_KEY = "variants"


def variant_info(manifest: Manifest, variant: str) -> dict[str, Any] | None:
    """The manifest's entry for ``variant`` (None when the folder has no such graphs)."""
    variants = manifest.extra.get(VARIANTS_KEY) or {}
    if not isinstance(variants, dict):
        raise ModelError(f"manifest {VARIANTS_KEY} is not an object")
    info = variants.get(variant)
    return info if isinstance(info, dict) else None


def variant_graph_files(model_dir: str | Path, manifest: Manifest, variant: str) -> dict[str, Path]:
    """The path of each graph of ``variant``, its SHA-256 checked; ModelError (one line) when
    the folder has none or one is missing or changed."""
    model_dir = Path(model_dir)
    info = variant_info(manifest, variant)
    if info is None:
        raise ModelError(
            f"{model_dir} has no {variant} graphs: export again with mtt-export CKPT OUT "
            "(it writes them unless --precision fp32)"
        )
    graphs = info.get("graphs")
    if not isinstance(graphs, dict) or any(g not in graphs for g in GRAPH_NAMES):
        raise ModelError(f"manifest {VARIANTS_KEY}.{variant} does not list all three graphs")
    files = {}
    for name in GRAPH_NAMES:
        entry = graphs[name]
        try:
            path, digest = model_dir / str(entry["file"]), str(entry["sha256"])
        except (KeyError, TypeError):
            raise ModelError(
                f"manifest {VARIANTS_KEY}.{variant}.{name} lacks file or sha256") from None
        if not path.is_file():
            raise ModelError(f"{variant} graph file missing: {path}")
        if sha256_of(path) != digest:
            raise ModelError(
                f"{path} does not match the SHA-256 in the manifest "
                "(changed or corrupted since export)"
            )
        files[name] = path
    return files


def fp32_graph_files(model_dir: str | Path, manifest: Manifest) -> dict[str, Path]:
    """The exported fp32 graphs (``load_manifest`` has checked their hashes)."""
    return {name: Path(model_dir) / manifest.graphs[name].file for name in GRAPH_NAMES}
