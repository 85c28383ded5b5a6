"""``precision="auto"``: the fastest variant this CPU runs natively and the model folder holds.

Candidates: fp32 on onnxruntime always; bf16 on OpenVINO where the CPU computes bf16 natively
(``NATIVE_BF16_FLAGS``) and OpenVINO is installed; int8 on onnxruntime, and on OpenVINO where it
is installed, where the folder holds int8 graphs. The choice is one of speed only; what each
variant does to accuracy, ``make bench`` measures beside fp32 (success AUC on ``uav-test`` and
``real``: ``benchmarks/results/variant_accuracy.md``).

Speed is measured, not assumed: which variant wins depends on more than the flags (on an
AVX2-only EPYC bf16 runs as f32 and int8 wins; with AMX, bf16 beats int8 by 2x). Each candidate
runs the per-frame graphs on the model's own shapes in alternating rounds, and the fastest
median wins unless it beats fp32 by less than ``MIN_GAIN`` (then fp32: the same speed at full
precision). The decision is cached per (model graphs, CPU, flags, threads, runtime versions)
under ``$MTT_HOME/cache/``, so later runs decide without timing; an unwritable cache only costs
the timing again.
"""

from __future__ import annotations

import hashlib
import json
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..defaults import mtt_home
from ..errors import MttError
from ..manifest import GRAPH_NAMES, Manifest, graphs_digest, load_manifest
from .cpu_features import (
    NATIVE_BF16_FLAGS,
    SPEED_FLAGS,
    cpu_flags,
    cpu_model,
    speed_flags_text,
)
from .protocol import Engine
from .threads import usable_cores
from .variants import VARIANTS_KEY, variant_info

AUTO = "auto"
CACHE_NAME = "auto-precision.json"
# A reduced precision must beat fp32 by this much to be chosen: below it the two are within
# the timing's noise on a shared machine, and fp32 is exact.
MIN_GAIN = 1.05
WARMUP_CALLS = 3  # per graph and candidate: onnxruntime and OpenVINO allocate on first runs
ROUNDS = 5  # alternating rounds of timing, every candidate once per round
CALLS_PER_ROUND = 2
# The per-frame graphs: what a frame's time is spent on (template_embed runs once per track).
FRAME_GRAPHS = GRAPH_NAMES[1:]


@dataclass(frozen=True)
class Candidate:
    precision: str
    backend: str

    @property
    def label(self) -> str:
        return f"{self.precision} on {self.backend}"


@dataclass(frozen=True)
class PrecisionChoice:
    """Which variant an engine runs and why: asked for, measured, from the cache, or by rule."""

    precision: str
    backend: str
    reason: str
    decided_by: str  # "asked" | "measured" | "cache" | "rule"
    cpu: str = ""
    flags: tuple[str, ...] = ()  # the SPEED_FLAGS this CPU has
    # Median per-frame graph time of each candidate measured, by Candidate.label.
    timings_ms: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "flags": list(self.flags)}

    def summary(self) -> str:
        """One line for a command's summary: the variant, why, and the CPU flags."""
        return (f"precision {self.precision} on {self.backend} ({self.decided_by}: "
                f"{self.reason}); CPU {self.cpu or 'unknown'}: {speed_flags_text(self.flags)}")


def this_cpu() -> tuple[str, tuple[str, ...]]:
    """This CPU's model name and which of SPEED_FLAGS it has: what every choice records."""
    return cpu_model(), tuple(f for f in SPEED_FLAGS if f in cpu_flags())


def asked_choice(precision: str, backend: str) -> PrecisionChoice:
    """The record of a precision the caller named."""
    return PrecisionChoice(precision, backend, "as asked", "asked", *this_cpu())


def openvino_installed() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def candidates(manifest: Manifest, flags: Iterable[str], openvino: bool,
               ) -> tuple[list[Candidate], list[str]]:
    """The variants auto may run here, fp32 first, and why each other one is left out."""
    flags = set(flags)
    found = [Candidate("fp32", "onnxruntime")]
    left_out = []
    native = [f for f in NATIVE_BF16_FLAGS if f in flags]
    if not native:
        left_out.append(f"bf16: no {' or '.join(NATIVE_BF16_FLAGS)} (it would run as f32)")
    elif not openvino:
        left_out.append("bf16: OpenVINO is not installed")
    else:
        found.append(Candidate("bf16", "openvino"))
    if variant_info(manifest, "int8") is None:
        left_out.append("int8: the folder has no int8 graphs")
    else:
        found.append(Candidate("int8", "onnxruntime"))
        if openvino:
            found.append(Candidate("int8", "openvino"))
        else:
            left_out.append("int8 on OpenVINO: OpenVINO is not installed")
    return found, left_out


def rule_choice(found: list[Candidate]) -> Candidate:
    """Without timing: bf16 where it is native, else int8 on onnxruntime, else fp32 (the order
    the figures in docs/precision.md give on the two kinds of CPU measured)."""
    for precision, backend in (("bf16", "openvino"), ("int8", "onnxruntime")):
        if Candidate(precision, backend) in found:
            return Candidate(precision, backend)
    return found[0]


def frame_feeds(manifest: Manifest, seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """Inputs of one target for each per-frame graph, on the manifest's shapes (values do not
    change what a convolution costs)."""
    rng = np.random.default_rng(seed)
    feeds = {}
    for graph in FRAME_GRAPHS:
        feeds[graph] = {t.name: rng.standard_normal((1, *t.per_target_shape()))
                        .astype(t.dtype) * 0.5 for t in manifest.graphs[graph].inputs}
    return feeds


def _frame_seconds(engine: Engine, feeds: dict[str, dict[str, np.ndarray]]) -> float:
    start = time.perf_counter()
    for graph in FRAME_GRAPHS:
        engine.run(graph, feeds[graph])
    return time.perf_counter() - start


def time_engines(engines: dict[str, Engine], feeds: dict[str, dict[str, np.ndarray]],
                 rounds: int = ROUNDS, calls: int = CALLS_PER_ROUND) -> dict[str, float]:
    """Median milliseconds per frame (the per-frame graphs once each) of every engine, timed in
    alternating rounds so that load from other processes hits all of them alike."""
    for engine in engines.values():
        for _ in range(WARMUP_CALLS):
            _frame_seconds(engine, feeds)
    samples: dict[str, list[float]] = {label: [] for label in engines}
    labels = list(engines)
    for r in range(rounds):
        for label in labels[r % len(labels):] + labels[:r % len(labels)]:
            samples[label] += [_frame_seconds(engines[label], feeds) for _ in range(calls)]
    return {label: 1e3 * statistics.median(s) for label, s in samples.items()}


def fastest(timings_ms: dict[str, float], found: list[Candidate]) -> Candidate:
    """The fastest candidate, unless it beats fp32 (``found[0]``) by less than MIN_GAIN."""
    best = min(found, key=lambda c: timings_ms[c.label])
    base = found[0]
    if best != base and timings_ms[base.label] < MIN_GAIN * timings_ms[best.label]:
        return base
    return best


def model_digest(manifest: Manifest) -> str:
    """A digest of every graph the folder holds (fp32 and variants), from the manifest."""
    variants = manifest.extra.get(VARIANTS_KEY) or {}
    return graphs_digest(manifest, json.dumps(variants, sort_keys=True, default=str))


def cache_key(digest: str, flags: Iterable[str], threads: int) -> str:
    import onnxruntime

    versions = [f"onnxruntime {onnxruntime.__version__}"]
    if openvino_installed():
        import openvino

        versions.append(f"openvino {openvino.__version__}")
    text = "|".join([digest, cpu_model(), ",".join(sorted(flags)), f"threads {threads}",
                     f"cores {usable_cores()}", *versions])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def cache_path() -> Path:
    return mtt_home() / "cache" / CACHE_NAME


def _read_cache(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _write_cache(path: Path, key: str, choice: PrecisionChoice) -> None:
    """Add ``choice`` under ``key``; a cache that cannot be written is left alone."""
    from ..atomic_output import write_text

    data = _read_cache(path)
    data[key] = {"precision": choice.precision, "backend": choice.backend,
                 "reason": choice.reason, "timings_ms": choice.timings_ms,
                 "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")
    except (OSError, MttError):
        pass


def _cached(path: Path, key: str, found: list[Candidate], cpu: str, flags: tuple[str, ...],
            ) -> PrecisionChoice | None:
    """The decision cached under ``key``, if it is still one of the candidates found."""
    entry = _read_cache(path).get(key)
    if not isinstance(entry, dict):
        return None
    chosen = Candidate(str(entry.get("precision")), str(entry.get("backend")))
    if chosen not in found:
        return None
    return PrecisionChoice(chosen.precision, chosen.backend,
                           f"{entry.get('reason', '')} (measured {entry.get('date', '?')})",
                           "cache", cpu, flags, dict(entry.get("timings_ms") or {}))


def _measured_reason(chosen: Candidate, timings_ms: dict[str, float], threads: int,
                     left_out: list[str]) -> str:
    times = ", ".join(f"{label} {ms:.1f}" for label, ms in
                      sorted(timings_ms.items(), key=lambda kv: kv[1]))
    text = (f"fastest of {times} ms per frame (per-frame graphs, median of "
            f"{ROUNDS * CALLS_PER_ROUND}, threads {threads or 'engine default'})")
    if chosen.precision == "fp32" and len(timings_ms) > 1:
        text += f"; reduced precisions kept only when {MIN_GAIN:g}x faster than fp32"
    return text + "".join(f"; {why}" for why in left_out)


def resolve_auto(
    model_dir: str | Path,
    build: Callable[[Candidate], Engine],
    threads: int = 0,
    flags: Iterable[str] | None = None,
    openvino: bool | None = None,
    measure: bool = True,
    cache: Path | None = None,
) -> tuple[PrecisionChoice, Engine | None]:
    """The variant auto runs for ``model_dir`` here, and, when it was measured, its engine
    (already built; None otherwise).

    ``build`` makes the engine of a candidate; ``flags`` and ``openvino`` stand in for this
    CPU's flags and whether OpenVINO is installed; ``measure=False`` decides by
    :func:`rule_choice` without timing or cache; ``cache``: the cache file (default
    ``$MTT_HOME/cache/auto-precision.json``)."""
    model_dir = Path(model_dir)
    manifest = load_manifest(model_dir)
    flags = frozenset(cpu_flags() if flags is None else flags)
    shown = tuple(f for f in SPEED_FLAGS if f in flags)
    found, left_out = candidates(manifest, flags,
                                 openvino_installed() if openvino is None else openvino)
    cpu = cpu_model()
    if len(found) == 1:
        reason = "the only variant that runs natively here" + "".join(
            f"; {why}" for why in left_out)
        return PrecisionChoice("fp32", "onnxruntime", reason, "rule", cpu, shown), None
    if not measure:
        chosen = rule_choice(found)
        reason = (f"{chosen.label}: first of bf16 (native), int8, fp32 that runs here, "
                  "not measured" + "".join(f"; {why}" for why in left_out))
        return PrecisionChoice(chosen.precision, chosen.backend, reason, "rule", cpu,
                               shown), None
    path = cache or cache_path()
    key = cache_key(model_digest(manifest), flags, threads)
    hit = _cached(path, key, found, cpu, shown)
    if hit is not None:
        return hit, None
    engines = {}
    for candidate in found:
        try:
            engines[candidate.label] = build(candidate)
        except MttError as exc:  # a runtime that cannot load a graph is left out, not fatal
            if candidate == found[0]:
                raise
            left_out.append(f"{candidate.label}: {exc}")
    found = [c for c in found if c.label in engines]
    timings = time_engines(engines, frame_feeds(manifest))
    chosen = fastest(timings, found)
    choice = PrecisionChoice(chosen.precision, chosen.backend,
                             _measured_reason(chosen, timings, threads, left_out), "measured",
                             cpu, shown, {k: round(v, 3) for k, v in timings.items()})
    _write_cache(path, key, choice)
    return choice, engines[chosen.label]
