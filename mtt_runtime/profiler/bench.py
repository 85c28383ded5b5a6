"""Speed of the runtime: the figures that ``mtt-bench`` and ``benchmarks/run_bench.py`` print.

Two layers. The figure computations are pure functions on lists of seconds, so they are tested on
hand-computed inputs: :func:`percentile`, :class:`StageSummary`, :func:`gflops_per_s`,
:func:`overhead_ratio`, :func:`targets_per_s`, :func:`speed_ratio`. The measurement is a
:class:`FrameLoop` (one tracker, one clip, N targets, batched or one by one) that times every
frame and keeps its state between calls, so a benchmark can interleave several configurations in
rounds and a busy machine's noise hits all of them alike; :func:`run_benchmark` is one loop on
one model folder, summarised into a :class:`BenchResult`.

Conventions (also in ``BenchResult.to_dict()["units"]``):

- One FLOP is half a multiply-accumulate: FLOPs = 2 x MACs (a MAC is one multiply and one add).
  The MACs are the manifest's, counted from the graphs per target and call
  (``mtt_export/graph_stats.py``); ``GFLOP/s = 2 * MACs * targets / seconds / 1e9``.
- Latencies are medians (p50) and 90th percentiles (p90) over the measured frames, warm-up
  frames excluded; the FPS is one over the median frame time, which a burst of load on a shared
  machine moves far less than the mean (the mean-based figure is given beside it).
- Graph time is the time of the per-frame graphs' ``Engine.run`` calls
  (``TrackResult.timings``); frame time is the time of the whole ``Tracker.advance`` call (for
  N targets one by one: of all N calls). ``overhead`` = frame time / graph time, per frame, median.

Torch-free, like the rest of ``mtt_runtime``: it runs on the deployment device itself.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtt_runtime.engines.cpu_features import SPEED_FLAGS, cpu_flags, cpu_model
from mtt_runtime.engines.factory import make_engine, precision_choice
from mtt_runtime.manifest import GRAPH_NAMES, Manifest
from mtt_runtime.tracker import STAGES, Box, TargetState, Tracker

FLOPS_PER_MAC = 2  # one multiply-accumulate = one multiply + one add
# The graphs that run every frame, and the stage of TrackResult.timings that times each.
FRAME_GRAPHS = GRAPH_NAMES[1:]
GRAPH_STAGE = {name: name for name in FRAME_GRAPHS}
# Generated clips longer than this are cycled instead: speed does not depend on which frame is
# tracked, and 100 frames of 640x360 already hold 70 MB.
MAX_CLIP_FRAMES = 100
FORMAT = "mtt-bench-1"
# Above this share of the CPUs used by other processes, the figures are flagged as noisy.
BUSY_SHARE = 0.10

UNITS = {
    "fps": "frames per second, 1 / median end-to-end frame time (all targets of the frame)",
    "fps_mean": "frames per second, measured frames / their total time",
    "targets_per_s": "targets tracked per second: targets x fps",
    "overhead": "median over frames of (end-to-end frame time / (temporal_correlation + "
                "mutual_transformer time)); 1.0 = no time outside the graphs",
    "overhead_mean": "total frame time / total graph time over the measured frames",
    "p50_ms, p90_ms": "median and 90th percentile (linear interpolation) in milliseconds",
    "macs": "multiply-accumulates of one call for ONE target, counted from the graph (manifest)",
    "flops": "2 x macs: one MAC = one multiply + one add = 2 FLOPs",
    "params": "parameters (weights) of the graph (manifest)",
    "gflops_per_s": "achieved: 2 x macs x targets / median time of the graph per frame / 1e9",
    "config.precision_choice": "the variant run (precision, backend), why (reason; decided_by: "
                               "asked, measured, cache or rule), the CPU and its speed flags",
}


# ---- figure computations (pure) -------------------------------------------------------------


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100) with linear interpolation between closest ranks.

    The value at fractional rank ``(n - 1) * q / 100`` of the sorted values (Hyndman and Fan's
    type 7, NumPy's default): [1, 2, 3, 4] has p50 = 2.5 and p90 = 3.7.
    """
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile q must be in [0, 100], got {q}")
    ordered = sorted(float(v) for v in values)
    if not ordered:
        raise ValueError("percentile of no values")
    rank = (len(ordered) - 1) * q / 100.0
    low = math.floor(rank)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (rank - low) * (ordered[high] - ordered[low])


@dataclass(frozen=True)
class StageSummary:
    """Latency of one stage over the measured frames, in milliseconds."""

    p50_ms: float
    p90_ms: float
    mean_ms: float
    samples: int

    @classmethod
    def from_seconds(cls, seconds: Sequence[float]) -> StageSummary:
        ms = [1e3 * float(s) for s in seconds]
        return cls(percentile(ms, 50), percentile(ms, 90), sum(ms) / len(ms), len(ms))

    def to_dict(self) -> dict[str, float | int]:
        return {"p50_ms": self.p50_ms, "p90_ms": self.p90_ms, "mean_ms": self.mean_ms,
                "samples": self.samples}


def gflops_per_s(macs: float, seconds: float) -> float:
    """Achieved GFLOP/s of ``macs`` multiply-accumulates done in ``seconds`` (FLOPs = 2 MACs)."""
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    return FLOPS_PER_MAC * float(macs) / float(seconds) / 1e9


def overhead_ratio(frame_seconds: float, graph_seconds: float) -> float:
    """End-to-end frame time over the time spent in the graphs (1.0: nothing outside them)."""
    if not graph_seconds > 0:
        raise ValueError(f"graph time must be positive, got {graph_seconds}")
    return float(frame_seconds) / float(graph_seconds)


def median_overhead(frame_seconds: Sequence[float], graph_seconds: Sequence[float]) -> float:
    """Median of the per-frame overhead ratios.

    Per frame, so a frame slowed down by someone else's process (which slows its graphs too)
    does not move the figure, as a ratio of totals would.
    """
    if len(frame_seconds) != len(graph_seconds):
        raise ValueError("one graph time per frame time is needed")
    return percentile(
        [overhead_ratio(f, g) for f, g in zip(frame_seconds, graph_seconds, strict=True)], 50
    )


def targets_per_s(targets: int, frame_seconds: float) -> float:
    """Targets tracked per second when one frame of ``targets`` targets takes ``frame_seconds``."""
    if not frame_seconds > 0:
        raise ValueError(f"frame time must be positive, got {frame_seconds}")
    return targets / float(frame_seconds)


def speed_ratio(slow_seconds: float, fast_seconds: float) -> float:
    """How many times faster: ``slow_seconds / fast_seconds`` (2.0: twice as fast)."""
    if not fast_seconds > 0 or not slow_seconds > 0:
        raise ValueError(f"times must be positive, got {slow_seconds} and {fast_seconds}")
    return float(slow_seconds) / float(fast_seconds)


# ---- measurement ----------------------------------------------------------------------------


@dataclass
class Samples:
    """Raw seconds per measured frame: end to end, and per stage (summed over a frame's calls)."""

    frame: list[float] = field(default_factory=list)
    stages: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    init: list[float] = field(default_factory=list)  # Tracker.start calls (template_embed)

    def graph_seconds(self) -> list[float]:
        """Per frame, the time in the per-frame graphs."""
        return [sum(v) for v in zip(*(self.stages[GRAPH_STAGE[g]] for g in FRAME_GRAPHS),
                                    strict=True)]


def target_boxes(box: Box, n: int, frame_shape: tuple[int, ...]) -> list[Box]:
    """``n`` boxes for a batch: ``box`` and copies shifted by a few pixels, kept in the frame.

    Speed does not depend on where the targets are, but distinct crops keep the batch honest
    (no target is a bit-identical copy of another).
    """
    x, y, w, h = (float(v) for v in box)
    height, width = frame_shape[:2]
    boxes = []
    for i in range(n):
        dx = 4.0 * ((i + 1) // 2) * (1 if i % 2 else -1)  # 0, +4, -4, +8, -8, ...
        dy = 2.0 * ((i + 1) // 2)
        boxes.append((min(max(x + dx, 0.0), width - w), min(max(y + dy, 0.0), height - h), w, h))
    return boxes


class FrameLoop:
    """One tracker over one clip with N targets, timing every frame; resumable.

    ``batched``: the N targets go through each graph as one batch (one ``advance`` call per
    frame); otherwise each target has its own state and its own ``advance`` call per frame, the
    way N independent trackers would run. Frames after the first cycle through the clip.
    """

    def __init__(
        self, tracker: Tracker, frames: Sequence[np.ndarray], boxes: Sequence[Box],
        batched: bool = True,
    ) -> None:
        if len(frames) < 2:
            raise ValueError("a clip of at least 2 frames is needed (init frame + one to track)")
        if not boxes:
            raise ValueError("no targets")
        self.tracker = tracker
        self.frames = frames
        self.boxes = list(boxes)
        self.batched = batched
        self.targets = len(self.boxes)
        self._next = 1
        self.init_seconds = 0.0
        self._groups: list[list[TargetState]] = []
        self.restart()

    def restart(self) -> None:
        """Initialise every target on the first frame (timed into ``init_seconds``)."""
        first = self.frames[0]
        start = time.perf_counter()
        if self.batched:
            self._groups = [self.tracker.start(first, self.boxes)]
        else:
            self._groups = [self.tracker.start(first, [b]) for b in self.boxes]
        self.init_seconds = time.perf_counter() - start
        self._next = 1

    def step(self) -> tuple[float, dict[str, float]]:
        """Track one frame; returns its end-to-end seconds and seconds per stage."""
        frame = self.frames[self._next]
        self._next = self._next + 1 if self._next + 1 < len(self.frames) else 1
        advance = self.tracker.advance
        if len(self._groups) == 1:
            start = time.perf_counter()
            self._groups[0], results = advance(frame, self._groups[0])
            elapsed = time.perf_counter() - start
            return elapsed, results[0].timings
        stages = dict.fromkeys(STAGES, 0.0)
        elapsed = 0.0
        for i, group in enumerate(self._groups):
            start = time.perf_counter()
            self._groups[i], results = advance(frame, group)
            elapsed += time.perf_counter() - start
            for stage, seconds in results[0].timings.items():
                stages[stage] += seconds
        return elapsed, stages

    def run(self, frames: int, warmup: int = 0, into: Samples | None = None) -> Samples:
        """``warmup`` untimed frames, then ``frames`` timed ones appended to ``into``."""
        samples = Samples() if into is None else into
        for _ in range(warmup):
            self.step()
        for _ in range(frames):
            elapsed, stages = self.step()
            samples.frame.append(elapsed)
            for stage in STAGES:
                samples.stages[stage].append(stages.get(stage, 0.0))
        return samples


@dataclass(frozen=True)
class GraphFigures:
    macs: int  # per target and call (manifest)
    params: int
    p50_ms: float | None  # median time per frame (all targets); None: not timed per frame
    gflops_per_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"macs": self.macs, "flops": FLOPS_PER_MAC * self.macs, "params": self.params,
                "p50_ms": self.p50_ms, "gflops_per_s": self.gflops_per_s}


@dataclass
class BenchResult:
    """The summary of one configuration's measured frames."""

    config: dict[str, Any]
    frame: StageSummary
    stages: dict[str, StageSummary]
    graphs: dict[str, GraphFigures]
    fps: float
    fps_mean: float
    targets_per_s: float
    overhead: float
    overhead_mean: float
    init_ms: float | None = None  # one Tracker.start of all targets (crops + template_embed)
    machine: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_samples(
        cls, samples: Samples, manifest: Manifest, config: dict[str, Any],
        machine: dict[str, Any] | None = None,
    ) -> BenchResult:
        if not samples.frame:
            raise ValueError("no measured frames")
        targets = int(config.get("targets", 1))
        frame = StageSummary.from_seconds(samples.frame)
        stages = {s: StageSummary.from_seconds(samples.stages[s]) for s in STAGES}
        graphs = {}
        for name in GRAPH_NAMES:
            spec = manifest.graphs[name]
            p50 = stages[GRAPH_STAGE[name]].p50_ms if name in GRAPH_STAGE else None
            rate = gflops_per_s(spec.macs * targets, p50 / 1e3) if p50 else None
            graphs[name] = GraphFigures(spec.macs, spec.params, p50, rate)
        graph_s = samples.graph_seconds()
        fps = 1e3 / frame.p50_ms
        return cls(
            config=dict(config),
            frame=frame,
            stages=stages,
            graphs=graphs,
            fps=fps,
            fps_mean=len(samples.frame) / sum(samples.frame),
            targets_per_s=targets_per_s(targets, frame.p50_ms / 1e3),
            overhead=median_overhead(samples.frame, graph_s),
            overhead_mean=overhead_ratio(sum(samples.frame), sum(graph_s)),
            init_ms=1e3 * percentile(samples.init, 50) if samples.init else None,
            machine=dict(machine or {}),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "config": self.config,
            "fps": self.fps,
            "fps_mean": self.fps_mean,
            "targets_per_s": self.targets_per_s,
            "overhead": self.overhead,
            "overhead_mean": self.overhead_mean,
            "frame": self.frame.to_dict(),
            "stages": {k: v.to_dict() for k, v in self.stages.items()},
            "graphs": {k: v.to_dict() for k, v in self.graphs.items()},
            "init_ms": self.init_ms,
            "machine": self.machine,
            "units": UNITS,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"


class CpuMeter:
    """How much of the machine's CPU time went to other processes while this one measured.

    The load average lags by a minute and counts our own threads; this compares the CPU time
    all CPUs spent busy (``/proc/stat``, steal included) with our own process's, over the same
    wall time. Linux only; elsewhere ``share()`` is None.
    """

    def __init__(self) -> None:
        self._start = self._read()

    @staticmethod
    def _read() -> tuple[float, float, float] | None:
        try:
            with open("/proc/stat") as f:
                fields = [int(v) for v in f.readline().split()[1:9]]
        except (OSError, ValueError):
            return None
        user, nice, system, _idle, _iowait, irq, softirq, steal = fields
        busy = (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")
        own = os.times()
        return busy, own.user + own.system, time.monotonic()

    def share(self) -> float | None:
        """Other processes' share of all CPUs since this meter started (0 = quiet, 1 = full)."""
        end = self._read()
        if self._start is None or end is None:
            return None
        return others_share(end[0] - self._start[0], end[1] - self._start[1],
                            end[2] - self._start[2], os.cpu_count() or 1)


def others_share(busy_s: float, own_s: float, wall_s: float, cores: int) -> float:
    """The fraction of ``cores`` x ``wall_s`` CPU time that was busy but not ours."""
    if not wall_s > 0 or cores < 1:
        raise ValueError("wall time and cores must be positive")
    return min(max((busy_s - own_s) / (wall_s * cores), 0.0), 1.0)


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages: how busy the machine was (None where unknown)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """What the figures came from: CPU, cores, load, library versions, date (no torch)."""
    import cv2
    import onnxruntime

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count()
    flags = cpu_flags()
    return {
        "cpu": cpu_model(),
        "cpu_flags": [f for f in SPEED_FLAGS if f in flags],
        "openvino": _openvino_version(),
        "logical_cores": os.cpu_count(),
        "usable_cores": usable,
        "load_average_1_5_15": load_average(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "onnxruntime": onnxruntime.__version__,
        "opencv": cv2.__version__,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }


def _openvino_version() -> str | None:
    try:
        import openvino
    except ImportError:
        return None
    return openvino.__version__


def bench_clip(frames: int, seed: int = 0) -> tuple[list[np.ndarray], Box]:
    """Frames of a generated 640x360 clip (at most MAX_CLIP_FRAMES; the loop cycles them) and
    the target's box in the first."""
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    clip = generate_clip(ClipSpec(frames=max(2, min(frames, MAX_CLIP_FRAMES)), seed=seed))
    return list(clip.frames), tuple(float(v) for v in clip.boxes[0])


def run_benchmark(
    model_dir: str | Path,
    frames: int = 50,
    threads: int = 0,
    targets: int = 1,
    provider: str = "CPUExecutionProvider",
    optimization: str = "all",
    warmup: int = 5,
    batched: bool = True,
    seed: int = 0,
    precision: str = "fp32",
    backend: str | None = None,
) -> BenchResult:
    """Track ``warmup`` + ``frames`` frames of a generated clip with ``targets`` targets.

    The sessions are made once, before anything is timed; the warm-up frames (onnxruntime
    allocates its arenas and picks kernels on the first runs) are excluded. A provider other
    than the CPU one falls back to the CPU for the nodes it cannot run. ``backend``
    (onnxruntime | openvino) runs ``precision`` on that runtime (``make_engine``).
    """
    if frames < 1 or targets < 1 or warmup < 0 or threads < 0:
        raise ValueError("frames and targets must be >= 1, warmup and threads >= 0")
    providers = (provider,) if provider == "CPUExecutionProvider" else (
        provider, "CPUExecutionProvider")
    engine = make_engine(model_dir, precision=precision, threads=threads, provider=providers,
                         optimization=optimization, backend=backend)
    tracker = Tracker(engine)
    clip_frames, box = bench_clip(warmup + frames + 1, seed)
    loop = FrameLoop(tracker, clip_frames, target_boxes(box, targets, clip_frames[0].shape),
                     batched)
    load_at_start = load_average()
    meter = CpuMeter()
    samples = Samples()
    # The first start is cold (first run of template_embed); the second one is the figure.
    loop.restart()
    samples.init.append(loop.init_seconds)
    loop.run(frames, warmup, samples)
    choice = precision_choice(tracker.engine)
    ran = choice.precision if choice else precision
    on_openvino = choice.backend == "openvino" if choice else precision == "bf16"
    config = {
        "model_dir": str(model_dir), "precision": ran, "precision_asked": precision,
        "precision_choice": choice.to_dict() if choice else None,
        "provider": "OpenVINO CPU" if on_openvino else provider, "threads": threads,
        "optimization": optimization, "targets": targets, "batched": batched,
        "frames": frames, "warmup": warmup, "clip": f"generated 640x360, seed {seed}",
    }
    share = meter.share()
    machine = {**machine_info(), "load_average_at_start": load_at_start,
               "other_processes_cpu_share": None if share is None else round(share, 3)}
    return BenchResult.from_samples(samples, tracker.engine.manifest, config, machine)


def format_table(result: BenchResult) -> str:
    """The human-readable report ``mtt-bench`` prints."""
    c = result.config
    mode = "batched" if c.get("batched", True) else "one by one"
    n = c.get("targets", 1)
    lines = [
        f"model {c.get('model_dir')}: {c.get('precision', 'fp32')} on {c.get('provider')}, "
        f"threads {c.get('threads')} (0: the engine chooses), optimization "
        f"{c.get('optimization')}, "
        f"{n} target{'s' if n != 1 else ''} ({mode}), {c.get('frames')} frames after "
        f"{c.get('warmup')} warm-up",
    ]
    choice = c.get("precision_choice")
    if choice:
        lines.append(f"precision {choice['precision']} on {choice['backend']} "
                     f"({choice['decided_by']}: {choice['reason']})")
    lines += [
        "",
        f"{'stage':<24}{'p50 ms':>10}{'p90 ms':>10}{'mean ms':>10}",
    ]
    for name, s in [*result.stages.items(), ("frame (end to end)", result.frame)]:
        lines.append(f"{name:<24}{s.p50_ms:>10.2f}{s.p90_ms:>10.2f}{s.mean_ms:>10.2f}")
    lines += ["", f"{'graph':<24}{'GMACs/target':>13}{'GFLOPs':>9}{'Mparams':>9}{'GFLOP/s':>9}"]
    for name, g in result.graphs.items():
        rate = "once" if g.gflops_per_s is None else f"{g.gflops_per_s:.1f}"
        lines.append(f"{name:<24}{g.macs / 1e9:>13.3f}{FLOPS_PER_MAC * g.macs / 1e9:>9.3f}"
                     f"{g.params / 1e6:>9.3f}{rate:>9}")
    lines += [
        "",
        f"FPS {result.fps:.2f} (median frame; mean {result.fps_mean:.2f}), "
        f"{result.targets_per_s:.2f} targets/s, overhead {result.overhead:.3f} "
        "(frame time / graph time)",
        "FLOPs = 2 x MACs; template_embed runs once per track"
        + ("" if result.init_ms is None else f" (init {result.init_ms:.1f} ms)"),
    ]
    m = result.machine
    if m:
        lines.append(f"machine: {m.get('cpu')} ({', '.join(m.get('cpu_flags') or []) or 'none'}"
                     f" of {', '.join(SPEED_FLAGS)}), {m.get('usable_cores')} cores, load "
                     f"average {m.get('load_average_1_5_15')}, onnxruntime "
                     f"{m.get('onnxruntime')}, openvino {m.get('openvino') or 'not installed'}")
        share = m.get("other_processes_cpu_share")
        if share is not None:
            lines.append(f"other processes used {share:.0%} of the CPUs while this measured"
                         + (" (noisy figures)" if share > BUSY_SHARE else ""))
    return "\n".join(lines)
