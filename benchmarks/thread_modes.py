"""How the tracker's three onnxruntime sessions should share the cores, measured side by side.

    python -m benchmarks.thread_modes MODEL_DIR CKPT [--frames 8] [--rounds 3] [--global]

Per-session pools with intra-op spinning on (onnxruntime's default, what the engine shipped
before), spinning off (what ``SessionConfig`` ships), spinning on for temporal_correlation only,
and the PyTorch reference at the same threads, interleaved in rounds on one clip. onnxruntime's
global thread pool is process-wide (every session of the process must then use it, and its size
is fixed before the first session), so ``--global`` measures it in a process of its own, beside
the reference again: compare the ratios to the reference across the two runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import onnxruntime as ort
import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mtt_export.checkpoint import load_checkpoint  # noqa: E402
from mtt_export.reference import reference_tracker  # noqa: E402
from mtt_runtime.engines.onnx_engine import OnnxEngine, SessionConfig  # noqa: E402
from mtt_runtime.profiler.bench import CpuMeter, FrameLoop, Samples, bench_clip  # noqa: E402
from mtt_runtime.tracker import Tracker  # noqa: E402


class _GlobalPool(SessionConfig):
    def session_options(self) -> ort.SessionOptions:
        opts = super().session_options()
        opts.use_per_session_threads = False
        return opts


def _mixed(model_dir: Path, threads: int) -> OnnxEngine:
    engine = OnnxEngine(model_dir, SessionConfig(threads, spinning=False))
    name = "temporal_correlation"
    engine.sessions[name] = ort.InferenceSession(
        str(model_dir / engine.manifest.graphs[name].file),
        sess_options=SessionConfig(threads, spinning=True).session_options(),
        providers=["CPUExecutionProvider"])
    return engine


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model_dir", type=Path)
    parser.add_argument("ckpt", type=Path)
    parser.add_argument("--frames", type=int, default=8, help="timed frames per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--global", dest="global_pool", action="store_true",
                        help="measure onnxruntime's global thread pool (2 threads)")
    args = parser.parse_args(argv)
    model = load_checkpoint(args.ckpt)
    if args.global_pool:
        ort.set_global_thread_pool_sizes(2, 1)
        configs = {"global_2t": lambda: Tracker(OnnxEngine(args.model_dir, _GlobalPool(0))),
                   "ref_2t": lambda: reference_tracker(model)}
    else:
        configs = {
            "spin_2t": lambda: Tracker(OnnxEngine(args.model_dir, SessionConfig(2, spinning=True))),
            "nospin_2t": lambda: Tracker(OnnxEngine(args.model_dir, SessionConfig(2))),
            "mixed_2t": lambda: Tracker(_mixed(args.model_dir, 2)),
            "ref_2t": lambda: reference_tracker(model),
            "spin_1t": lambda: Tracker(OnnxEngine(args.model_dir, SessionConfig(1, spinning=True))),
        }
    frames, box = bench_clip(60)
    loops = {}
    for name, make in configs.items():
        torch.set_num_threads(1 if name.endswith("1t") else 2)
        loops[name] = FrameLoop(make(), frames, [box])
        loops[name].run(0, 3)
    samples = {n: Samples() for n in configs}
    for r in range(args.rounds):
        meter = CpuMeter()
        for n in configs if r % 2 == 0 else list(reversed(configs)):
            torch.set_num_threads(1 if n.endswith("1t") else 2)
            loops[n].run(args.frames, 1, samples[n])
        print(f"round {r + 1}: other processes used {meter.share() or 0:.0%} of the CPUs",
              file=sys.stderr, flush=True)
    ref = statistics.median(samples["ref_2t"].frame)
    for n, s in samples.items():
        frame = statistics.median(s.frame)
        tc = statistics.median(s.stages["temporal_correlation"])
        mt = statistics.median(s.stages["mutual_transformer"])
        print(f"{n:10s} frame p50 {1e3 * frame:7.1f} ms  FPS {1 / frame:6.2f}  "
              f"temporal_correlation {1e3 * tc:6.1f}  mutual_transformer {1e3 * mt:5.1f}  "
              f"vs reference {ref / frame:5.2f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
