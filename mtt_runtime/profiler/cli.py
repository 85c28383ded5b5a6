"""``mtt-bench``: how fast the runtime tracks on this machine (the command to run on the device).

Every option is checked, and the model loaded, before the first frame is timed, so a mistake
costs no benchmark time. The JSON file replaces its target only when complete.
"""

from __future__ import annotations

import math
from pathlib import Path

import click
import onnxruntime as ort

from mtt_runtime.atomic_output import check_writable, write_text
from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.engines.factory import BACKENDS, preflight
from mtt_runtime.engines.precision import AUTO, PRECISION_CHOICES, check_precision
from mtt_runtime.engines.threads import check_threads
from mtt_runtime.errors import InputError
from mtt_runtime.frontends.cli_support import MttCommand, user_errors
from mtt_runtime.manifest import load_manifest
from mtt_runtime.profiler.bench import format_table, run_benchmark

PROG = "mtt-bench"
OPTIMIZATIONS = ("disable", "basic", "extended", "all")
# Short names for the execution providers a user is likely to type.
PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "trt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
}


def resolve_provider(name: str) -> str:
    """An onnxruntime provider name (or alias) that this onnxruntime build has; else InputError."""
    full = PROVIDER_ALIASES.get(name.lower(), name)
    available = ort.get_available_providers()
    if full not in available:
        raise InputError(
            f"--provider {name}: not available in this onnxruntime "
            f"(available: {', '.join(available)})"
        )
    return full




@click.command(PROG, cls=MttCommand)
@click.argument("model_dir", type=click.Path(path_type=Path), metavar="[MODEL_DIR]",
                required=False)
@click.option("--frames", type=int, default=50, show_default=True, metavar="N",
              help="Frames timed (after the warm-up).")
@click.option("--warmup", type=int, default=5, show_default=True, metavar="N",
              help="Frames run first and not timed (onnxruntime allocates on its first runs).")
@click.option("--threads", type=int, default=0, show_default=True, metavar="T",
              help="Engine threads, at most the usable cores (0: the engine chooses).")
@click.option("--precision", default=AUTO, show_default=True,
              help=f"Network precision: {' | '.join(PRECISION_CHOICES)} (auto: the fastest "
                   "variant this CPU runs natively and the model holds, measured once and "
                   "cached; bf16 runs on OpenVINO; int8 needs the model's int8 graphs).")
@click.option("--backend", type=click.Choice(BACKENDS), default=None,
              help="Runtime of the variant (default: onnxruntime for fp32 and int8, openvino "
                   "for bf16; auto chooses its own).")
@click.option("--targets", type=int, default=1, show_default=True, metavar="N",
              help="Targets per frame, batched through the graphs.")
@click.option("--one-by-one", is_flag=True,
              help="Run the --targets targets one advance() call each instead of batched.")
@click.option("--provider", default="CPUExecutionProvider", show_default=True, metavar="P",
              help="onnxruntime execution provider (or cpu, cuda, tensorrt); falls back to "
                   "the CPU for the nodes it cannot run.")
@click.option("--optimization", type=click.Choice(OPTIMIZATIONS), default="all",
              show_default=True, help="onnxruntime graph optimisation level.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the generated clip.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None,
              metavar="FILE", help="Also write every figure to FILE as JSON.")
@user_errors(PROG)
def bench_main(
    model_dir: Path | None, frames: int, warmup: int, threads: int, precision: str,
    backend: str | None, targets: int, one_by_one: bool, provider: str, optimization: str,
    seed: int, json_path: Path | None,
) -> None:
    """Time the runtime on MODEL_DIR (an exported model; default $MTT_MODEL, else the demo
    model that make demo builds) over a generated clip.

    Prints, per stage (crop, temporal_correlation graph, mutual_transformer graph,
    decode_update), the median and 90th-percentile latency; the end-to-end FPS and
    targets/s; the overhead (frame time / time in the graphs); the MACs, FLOPs and
    parameters of each graph (from the manifest, per target) and the GFLOP/s each
    achieves. One FLOP = one multiply or add: FLOPs = 2 x MACs. Needs no torch.

    \b
    --json FILE holds at least
      {"fps": F, "targets_per_s": T, "overhead": R,
       "stages": {NAME: {"p50_ms": A, "p90_ms": B}},
       "graphs": {NAME: {"macs": M, "params": P, "gflops_per_s": G}},
       "config": {"precision": VARIANT, "precision_choice": {"precision", "backend",
                  "reason", "decided_by", "cpu", "flags", "timings_ms"}, ...}}
    plus machine (CPU, cores, load, versions) and units (what each key means).

    Timings on a machine that is busy with other work are noisy: look at the load
    average it prints. Errors exit with code 2.

    \b
    Example:
      mtt-bench --frames 100 --threads 4        (the demo model)
      mtt-bench model/ --targets 8 --json bench8.json
      mtt-bench model/ --provider cuda --frames 200
    """
    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    if warmup < 0:
        raise InputError(f"--warmup must be 0 or more, got {warmup}")
    check_threads(threads, "--threads")
    check_precision(precision, "--precision")
    if targets < 1:
        raise InputError(f"--targets must be at least 1, got {targets}")
    if seed < 0:
        raise InputError(f"--seed must be 0 or more, got {seed}")
    provider = resolve_provider(provider)
    if json_path is not None:
        check_writable(json_path, "--json")
    model_dir = resolve_model_dir(model_dir)
    load_manifest(model_dir)  # a one-line ModelError now rather than after the clip is made
    if backend is not None and precision == AUTO:
        raise InputError("--backend: --precision auto chooses the backend itself")
    if backend == "onnxruntime" and precision == "bf16":
        raise InputError("--backend onnxruntime: bf16 runs on openvino only")
    for note in preflight(model_dir, precision, threads, backend):
        click.echo(f"{PROG}: note: {note}", err=True)

    result = run_benchmark(
        model_dir, frames=frames, threads=threads, targets=targets, provider=provider,
        optimization=optimization, warmup=warmup, batched=not one_by_one, seed=seed,
        precision=precision, backend=backend,
    )
    click.echo(format_table(result))
    if json_path is not None:
        figures = [result.fps, result.targets_per_s, result.overhead]
        if not all(math.isfinite(v) for v in figures):  # pragma: no cover - a bug if it happens
            raise RuntimeError(f"non-finite figures: {figures}")
        write_text(json_path, result.to_json(), "--json")
        click.echo(f"wrote {json_path}")
