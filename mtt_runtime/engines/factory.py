"""``make_engine``: the engine that runs a model folder at a given precision.

| precision | graphs | engine |
|---|---|---|
| fp32 | the exported ones | onnxruntime (``OnnxEngine``), any execution provider |
| bf16 | the exported ones | OpenVINO's CPU runtime, inference precision hint bf16 |
| int8 | the folder's int8 variant | ``INT8_BACKEND`` (see below), or OpenVINO |
| auto | the fastest of the above that runs natively here (``auto_precision``) | |

Every engine it makes carries a ``PrecisionChoice`` (``precision_choice(engine)``): the variant,
the backend, and why (asked for, measured, cached or by rule), with the CPU's flags.

Every check that needs no model loading (precision, threads, provider for OpenVINO) comes first.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..manifest import load_manifest
from .auto_precision import (
    AUTO,
    Candidate,
    PrecisionChoice,
    asked_choice,
    resolve_auto,
    this_cpu,
)
from .onnx_engine import OnnxEngine, SessionConfig
from .precision import PrecisionError, check_precision, import_openvino
from .protocol import Engine
from .threads import check_threads
from .variants import variant_graph_files

CPU = "CPUExecutionProvider"
BACKENDS = ("onnxruntime", "openvino")
# Which runtime runs the int8 graphs when int8 is asked for. Both run the same QDQ graphs;
# onnxruntime needs no extra package (docs/precision.md has the two side by side; auto times
# both and keeps the faster).
INT8_BACKEND = "onnxruntime"


def default_backend(precision: str) -> str:
    return {"fp32": "onnxruntime", "bf16": "openvino", "int8": INT8_BACKEND}[precision]


def preflight(
    model_dir: str | Path, precision: str = "fp32", threads: int = 0, backend: str | None = None,
) -> list[str]:
    """The checks ``make_engine`` makes before it loads a graph (precision, threads, the
    OpenVINO package, the int8 graphs), as the same one-line errors; returns the notes the
    engine will give (bf16 running as f32)."""
    check_precision(precision)
    check_threads(threads)
    if precision == AUTO:  # auto runs only what is native here and what the folder holds
        load_manifest(model_dir)
        return []
    backend = backend or default_backend(precision)
    notes: list[str] = []
    if backend == "openvino":
        from .openvino_engine import bf16_note

        import_openvino(precision)
        note = bf16_note() if precision == "bf16" else None
        notes += [note] if note else []
    if precision == "int8":
        variant_graph_files(model_dir, load_manifest(model_dir), "int8")
    return notes


def engine_notes(engine: Engine) -> list[str]:
    """What an engine has to tell its user (OpenVinoEngine's fallback note; none for others)."""
    return list(getattr(engine, "notes", []))


def precision_choice(engine: Engine) -> PrecisionChoice | None:
    """The variant ``make_engine`` chose for ``engine`` and why (None: not made by it)."""
    return getattr(engine, "precision_choice", None)


def make_engine(
    model_dir: str | Path,
    precision: str = "fp32",
    threads: int = 0,
    provider: str | Sequence[str] = CPU,
    optimization: str = "all",
    backend: str | None = None,
) -> Engine:
    """The engine for ``model_dir`` at ``precision`` (fp32 | bf16 | int8 | auto).

    ``threads``: 0 (the runtime chooses) up to the usable cores, else ValueError. ``provider``:
    onnxruntime's execution provider(s), for the onnxruntime backend only. ``backend``:
    onnxruntime or openvino (default: onnxruntime for fp32, openvino for bf16,
    ``INT8_BACKEND`` for int8); bf16 exists only on openvino. A missing ``openvino`` package
    is a one-line ``MissingExtraError`` naming the extra; int8 on a folder without int8 graphs
    a one-line ``ModelError``. ``auto`` measures the variants that run natively here on the
    CPU provider (``auto_precision.resolve_auto``), and runs fp32 on any other provider.
    """
    check_precision(precision)
    check_threads(threads)
    providers = (provider,) if isinstance(provider, str) else tuple(provider)
    if precision == AUTO:
        return _auto_engine(model_dir, threads, providers, optimization, backend)
    engine = _engine(model_dir, precision, threads, providers, optimization, backend)
    engine.precision_choice = asked_choice(precision, backend or default_backend(precision))
    return engine


def _auto_engine(model_dir: str | Path, threads: int, providers: tuple[str, ...],
                 optimization: str, backend: str | None) -> Engine:
    if backend is not None:
        raise PrecisionError("precision auto chooses the backend itself: give a precision "
                             "with the backend")
    if providers != (CPU,):
        engine = _engine(model_dir, "fp32", threads, providers, optimization, None)
        engine.precision_choice = PrecisionChoice(
            "fp32", "onnxruntime", f"auto chooses among CPU variants; {', '.join(providers)} "
            "runs fp32", "rule", *this_cpu())
        return engine

    def build(candidate: Candidate) -> Engine:
        return _engine(model_dir, candidate.precision, threads, providers, optimization,
                       candidate.backend)

    choice, engine = resolve_auto(model_dir, build, threads)
    if engine is None:
        engine = build(Candidate(choice.precision, choice.backend))
    engine.precision_choice = choice
    return engine


def _engine(model_dir: str | Path, precision: str, threads: int, providers: tuple[str, ...],
            optimization: str, backend: str | None) -> Engine:
    backend = backend or default_backend(precision)
    if backend not in BACKENDS:
        raise PrecisionError(f"backend {backend!r}: not one of {', '.join(BACKENDS)}")
    if backend == "openvino":
        if providers != (CPU,):
            raise PrecisionError(
                f"precision {precision} runs on OpenVINO's CPU runtime: provider "
                f"{', '.join(providers)} is onnxruntime's and does not apply")
        from .openvino_engine import OpenVinoEngine

        return OpenVinoEngine(model_dir, precision=precision, threads=threads)
    if precision == "bf16":
        raise PrecisionError(
            "precision bf16 runs on OpenVINO only (onnxruntime's CPU kernels have no bf16 "
            "convolutions)")
    if providers[-1] != CPU:  # the CPU runs what another provider cannot
        providers = (*providers, CPU)
    config = SessionConfig(threads, providers, optimization)
    if precision == "fp32":
        return OnnxEngine(model_dir, config)
    manifest = load_manifest(model_dir)
    return OnnxEngine(model_dir, config, manifest,
                      graph_files=variant_graph_files(model_dir, manifest, "int8"))
