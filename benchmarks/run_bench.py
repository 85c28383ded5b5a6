"""``make bench``: the runtime's speed on this machine, every comparison measured in one run.

    python benchmarks/run_bench.py --out benchmarks/results [--frames N] [--quick]
                                   [--readme README.md]

Builds the full-size network with seeded random weights (speed does not depend on the values),
exports it to a temporary folder, generates one clip, and tracks it with every configuration:

- the runtime against the PyTorch reference tracker (the same ``Tracker`` on the eager model),
  both at 1 and at 2 threads (``torch.set_num_threads`` matches onnxruntime's intra-op threads);
- the runtime's overhead: end-to-end frame time / time in the two per-frame graphs;
- 1, 4 and 8 targets batched through the graphs against the same targets run one by one;
- onnxruntime's graph optimisation levels disable / basic / extended / all;
- the MACs and parameters: the paper's thop convention (``benchmarks/counts.py``) and the true
  counts from the exported graphs, beside the paper's MT-Track and TCTrack figures;
- the precision variants side by side: fp32 (onnxruntime), bf16 (OpenVINO, inference
  precision bf16), int8 on onnxruntime and on OpenVINO (the graphs ``mtt-export`` writes,
  calibrated on its default frames, ``mtt_export/calibration.py``) and ``auto`` (what
  ``precision="auto"`` chose here, and why), each at 1 and 2 threads and with 8 targets
  batched; the OpenVINO rows are left out, with a note, where OpenVINO is not installed;
- with ``--accuracy MODEL_DIR`` (the trained demo model; ``make bench`` passes it), every
  variant's success AUC on ``uav-test`` and ``real`` beside fp32's
  (``benchmarks/variant_accuracy.py``);
- onnxruntime's intra-op spinning: SessionConfig's default (off) against spinning on;
- where the graph time goes by op type (onnxruntime's profiler, on separate sessions).

A shared machine's load comes and goes, so no configuration runs all its frames in one block:
the configurations take turns in rounds (the order reversed every other round), each round
starts with an untimed frame (caches and thread pools of the previous configuration), and every
figure is a median over the pooled frames. Each configuration keeps its tracker sessions and its
targets' state from round to round; the sessions are made once, before anything is timed. Each
round also records how much CPU other processes took (``CpuMeter``), and the tables carry a
warning when that was more than 10%.

Writes ``OUT/bench.json`` (every figure, the raw per-configuration summaries and the machine) and
``OUT/bench.md`` (the tables), prints the Markdown, and with ``--readme FILE`` replaces the part
of FILE between ``<!-- bench:begin -->`` and ``<!-- bench:end -->`` with the summary table.
``--quick`` is a smoke run: a quarter-width network and a few frames (its figures say nothing
about the full-size network's speed).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks.counts import counts  # noqa: E402
from mtt_export.calibration import default_calibration  # noqa: E402
from mtt_export.config import ModelConfig  # noqa: E402
from mtt_export.export import export_model  # noqa: E402
from mtt_export.quantize import quantize_model  # noqa: E402
from mtt_export.random_init import seeded_random_model  # noqa: E402
from mtt_export.reference import reference_tracker  # noqa: E402
from mtt_runtime.atomic_output import write_text  # noqa: E402
from mtt_runtime.engines.cpu_features import speed_flags_text  # noqa: E402
from mtt_runtime.engines.factory import make_engine, precision_choice  # noqa: E402
from mtt_runtime.engines.onnx_engine import OnnxEngine, SessionConfig  # noqa: E402
from mtt_runtime.engines.precision import OPENVINO_EXTRA  # noqa: E402
from mtt_runtime.engines.protocol import Engine  # noqa: E402
from mtt_runtime.manifest import Manifest, load_manifest  # noqa: E402
from mtt_runtime.profiler.bench import (  # noqa: E402
    BUSY_SHARE,
    FRAME_GRAPHS,
    BenchResult,
    CpuMeter,
    FrameLoop,
    Samples,
    bench_clip,
    load_average,
    machine_info,
    speed_ratio,
    target_boxes,
)
from mtt_runtime.tracker import STAGES, Tracker  # noqa: E402

PROG = "run_bench.py"
THREADS = (1, 2)
TARGETS = (1, 4, 8)
OPTIMIZATIONS = ("disable", "basic", "extended", "all")
README_BEGIN = "<!-- bench:begin -->"
README_END = "<!-- bench:end -->"

# The targets on the 2-core development machine (full-size network).
TARGET_SPEEDUP = 1.3  # fp32 runtime vs PyTorch reference, same clip and threads
TARGET_BF16 = 3.0  # bf16 runtime vs fp32 runtime, same threads
TARGET_BF16_FPS = 50.0  # bf16 runtime, 1 target, main threads
TARGET_OVERHEAD = 1.05  # end-to-end frame time / graph time
PRECISIONS = ("fp32", "bf16", "int8")
# More variants, each a precision on a backend: int8 on OpenVINO, and what auto chooses.
EXTRA_VARIANTS = {"int8_openvino": ("int8", "openvino"), "auto": ("auto", None)}
VARIANT_ENGINES = {"bf16": ("bf16", "openvino"), "int8": ("int8", "onnxruntime"),
                   **EXTRA_VARIANTS}
N_BATCH = 8  # targets of the batched precision rows

# What a missed target's note says: the measured figures that explain it.
WHY_SPEEDUP = (
    "The frame is {graph_share:.1%} network, and the network is convolutions (Conv: "
    "{conv_share:.0%} of temporal_correlation's node time in onnxruntime's profile). Spinning "
    "on: {spin:.2f} x the reference."
)
WHY_BF16 = (
    "bf16 per graph: temporal_correlation {tc_bf16:.1f} ms vs {tc_fp32:.1f} ms fp32, "
    "mutual_transformer {mt_bf16:.1f} ms vs {mt_fp32:.1f} ms; the frame also spends "
    "{outside:.1f} ms outside the graphs (crop, decode)."
)
WHY_OVERHEAD = (
    "Time outside the graphs (crop {crop:.2f} ms, decode and update {decode:.2f} ms) is "
    "{outside:.1%} of the fp32 frame."
)


@dataclass(frozen=True)
class Config:
    name: str
    engine: str  # "runtime" or "reference"
    threads: int
    targets: int = 1
    batched: bool = True
    optimization: str = "all"
    # onnxruntime's intra-op spinning: None = as SessionConfig sets it (off); True = on.
    spinning: bool | None = None
    precision: str = "fp32"

    def to_dict(self) -> dict[str, Any]:
        runtime = self.engine == "runtime"
        return {"engine": self.engine, "threads": self.threads, "targets": self.targets,
                "batched": self.batched, "optimization": self.optimization if runtime else None,
                "spinning": ("engine default" if self.spinning is None else self.spinning)
                if runtime else None, "precision": self.precision if runtime else "fp32"}


def plan(main_threads: int, with_openvino: bool = True) -> list[Config]:
    """Every configuration; "runtime" (main threads, 1 target, level all) serves several rows."""
    configs = [Config("runtime", "runtime", main_threads),
               Config("reference", "reference", main_threads)]
    for t in THREADS:
        if t != main_threads:
            configs += [Config(f"runtime_{t}t", "runtime", t),
                        Config(f"reference_{t}t", "reference", t)]
    configs += [Config(f"opt_{level}", "runtime", main_threads, optimization=level)
                for level in OPTIMIZATIONS if level != "all"]
    for n in TARGETS:
        if n > 1:
            configs += [Config(f"batched_{n}", "runtime", main_threads, n, True),
                        Config(f"one_by_one_{n}", "runtime", main_threads, n, False)]
    configs.append(Config("spin", "runtime", main_threads, spinning=True))
    if with_openvino:
        for p in PRECISIONS[1:]:
            configs += [Config(f"{p}_{t}t", "runtime", t, precision=p) for t in THREADS]
            configs.append(Config(f"{p}_batched_{N_BATCH}", "runtime", main_threads, N_BATCH,
                                  precision=p))
    return configs


def variant_plan(main_threads: int, with_openvino: bool = True) -> list[Config]:
    """The EXTRA_VARIANTS rows (int8 on OpenVINO only where it is installed)."""
    configs = []
    for p in EXTRA_VARIANTS:
        if p == "int8_openvino" and not with_openvino:
            continue
        configs += [Config(f"{p}_{t}t", "runtime", t, precision=p) for t in THREADS]
        configs.append(Config(f"{p}_batched_{N_BATCH}", "runtime", main_threads, N_BATCH,
                              precision=p))
    return configs


def precision_name(precision: str, threads: int, main_threads: int, targets: int = 1) -> str:
    """The configuration of a precision row: fp32 rows are the runtime's own."""
    if precision == "fp32":
        return (config_name(threads, main_threads) if targets == 1
                else f"batched_{targets}")
    return f"{precision}_{threads}t" if targets == 1 else f"{precision}_batched_{targets}"


def threads_text(n: int) -> str:
    return f"{n} thread{'s' if n != 1 else ''}"


def config_name(threads: int, main_threads: int, engine: str = "runtime") -> str:
    return engine if threads == main_threads else f"{engine}_{threads}t"


def measure(
    configs: Sequence[Config], make_tracker: Callable[[Config], Tracker],
    frames: Sequence[np.ndarray], box: tuple[float, float, float, float],
    n_frames: int, rounds: int, warmup: int, log: Callable[[str], None],
) -> tuple[dict[str, Samples], list[Any]]:
    """Every configuration's samples, the configurations taking turns in ``rounds`` rounds."""
    loops, samples = {}, {}
    for c in configs:
        if c.engine == "reference":
            torch.set_num_threads(c.threads)
        loop = FrameLoop(make_tracker(c), frames, target_boxes(box, c.targets, frames[0].shape),
                         c.batched)
        loop.run(0, warmup)  # the first runs allocate and pick kernels: never timed
        loops[c.name], samples[c.name] = loop, Samples()
        samples[c.name].init.append(loop.init_seconds)
    per_round = [n_frames // rounds + (1 if r < n_frames % rounds else 0) for r in range(rounds)]
    loads: list[Any] = [load_average()]
    for r, count in enumerate(per_round):
        order = configs if r % 2 == 0 else list(reversed(configs))
        started = time.perf_counter()
        meter = CpuMeter()
        for c in order:
            if c.engine == "reference":
                torch.set_num_threads(c.threads)
            # One untimed frame: the previous configuration left other threads' caches warm.
            loops[c.name].run(count, 1, samples[c.name])
        share = meter.share()
        loads.append({"load_average": load_average(),
                      "other_processes_cpu_share": None if share is None else round(share, 3)})
        log(f"round {r + 1}/{rounds}: {count} frames per configuration in "
            f"{time.perf_counter() - started:.0f} s, other processes used "
            f"{'?' if share is None else f'{share:.0%}'} of the CPUs")
    return samples, loads


def config_engine(model_dir: Path, c: Config) -> Engine:
    """The engine of a runtime configuration: its precision, threads, level and spinning."""
    if c.precision != "fp32":
        precision, backend = VARIANT_ENGINES[c.precision]
        return make_engine(model_dir, precision=precision, threads=c.threads, backend=backend)
    spinning = {} if c.spinning is None else {"spinning": c.spinning}
    return OnnxEngine(model_dir, SessionConfig(c.threads, optimization=c.optimization,
                                               **spinning))


# ---- the figures ----------------------------------------------------------------------------


def comparisons(results: dict[str, BenchResult], main_threads: int) -> dict[str, Any]:
    """The side-by-side figures, all from medians of the pooled frames."""
    def p50_s(name: str) -> float:
        return results[name].frame.p50_ms / 1e3

    out: dict[str, Any] = {"speedup_vs_reference": {}, "threads": {}, "targets": {},
                           "optimization": {}}
    for t in THREADS:
        rt, ref = config_name(t, main_threads), config_name(t, main_threads, "reference")
        graphs = {g: speed_ratio(results[ref].stages[g].p50_ms, results[rt].stages[g].p50_ms)
                  for g in FRAME_GRAPHS}
        out["speedup_vs_reference"][str(t)] = {
            "frame": speed_ratio(p50_s(ref), p50_s(rt)), **graphs,
            "runtime_fps": results[rt].fps, "reference_fps": results[ref].fps,
        }
    for engine in ("runtime", "reference"):
        fps = {str(t): results[config_name(t, main_threads, engine)].fps for t in THREADS}
        out["threads"][engine] = {
            "fps": fps, "scaling": fps[str(THREADS[-1])] / fps[str(THREADS[0])],
        }
    for n in TARGETS:
        batched = results["runtime" if n == 1 else f"batched_{n}"]
        serial = results["runtime" if n == 1 else f"one_by_one_{n}"]
        out["targets"][str(n)] = {
            "batched_targets_per_s": batched.targets_per_s,
            "one_by_one_targets_per_s": serial.targets_per_s,
            "ratio": batched.targets_per_s / serial.targets_per_s,
        }
    fps = {level: results["runtime" if level == "all" else f"opt_{level}"].fps
           for level in OPTIMIZATIONS}
    best = max(fps, key=fps.__getitem__)
    out["optimization"] = {
        "fps": fps, "best": best, "best_vs_disable": fps[best] / fps["disable"],
        "best_vs_all": fps[best] / fps["all"],
    }
    out["overhead"] = results["runtime"].overhead
    if "spin" in results:
        out["spinning_on"] = {
            "fps": results["spin"].fps,
            "speedup_vs_reference": speed_ratio(p50_s("reference"), p50_s("spin")),
            "shipped_vs_spinning": speed_ratio(p50_s("spin"), p50_s("runtime")),
        }
    out["precision"] = {}
    for p in (*PRECISIONS, *EXTRA_VARIANTS):
        names = {t: precision_name(p, t, main_threads) for t in THREADS}
        if not all(n in results for n in names.values()):
            continue
        fp32 = {t: precision_name("fp32", t, main_threads) for t in THREADS}
        batch = precision_name(p, main_threads, main_threads, N_BATCH)
        out["precision"][p] = {
            "fps": {str(t): results[n].fps for t, n in names.items()},
            "vs_fp32": {str(t): speed_ratio(p50_s(fp32[t]), p50_s(n)) for t, n in names.items()},
            "vs_reference": {str(t): speed_ratio(
                p50_s(config_name(t, main_threads, "reference")), p50_s(n))
                for t, n in names.items()},
            "overhead": results[names[main_threads]].overhead,
            f"batched_{N_BATCH}_targets_per_s": results[batch].targets_per_s,
        }
    return out


def conv_share(profile: dict[str, dict[str, float]], graph: str = "temporal_correlation") -> float:
    """The share of a graph's node time spent in Conv ops (NaN without a profile)."""
    ops = profile.get(graph, {})
    total = sum(ops.values())
    return ops.get("Conv", 0.0) / total if total > 0 else math.nan


def check_targets(
    results: dict[str, BenchResult], comp: dict[str, Any], main_threads: int,
    profile: dict[str, dict[str, float]] | None = None,
) -> list[dict[str, Any]]:
    """Each target: the figure, whether it is met, and the note when it is not."""
    main = results["runtime"]
    speedup = comp["speedup_vs_reference"][str(main_threads)]["frame"]
    outside = main.stages["crop"].p50_ms + main.stages["decode_update"].p50_ms
    spin = comp.get("spinning_on", {}).get("speedup_vs_reference", math.nan)
    rows: list[dict[str, Any]] = [{
        "target": f"fp32 runtime >= {TARGET_SPEEDUP} x PyTorch reference "
                  f"({threads_text(main_threads)})",
        "value": speedup, "met": speedup >= TARGET_SPEEDUP,
        "note": "" if speedup >= TARGET_SPEEDUP else WHY_SPEEDUP.format(
            graph_share=1.0 / main.overhead_mean, conv_share=conv_share(profile or {}),
            spin=spin),
    }]
    bf16 = comp["precision"].get("bf16")
    if bf16 is not None:
        b = results[precision_name("bf16", main_threads, main_threads)]
        why = WHY_BF16.format(
            tc_bf16=b.stages["temporal_correlation"].p50_ms,
            tc_fp32=main.stages["temporal_correlation"].p50_ms,
            mt_bf16=b.stages["mutual_transformer"].p50_ms,
            mt_fp32=main.stages["mutual_transformer"].p50_ms,
            outside=b.stages["crop"].p50_ms + b.stages["decode_update"].p50_ms)
        ratio, fps = bf16["vs_fp32"][str(main_threads)], b.fps
        rows.append({"target": f"bf16 >= {TARGET_BF16} x fp32 runtime "
                               f"({threads_text(main_threads)})",
                     "value": ratio, "met": ratio >= TARGET_BF16,
                     "note": "" if ratio >= TARGET_BF16 else why})
        rows.append({"target": f"bf16 >= {TARGET_BF16_FPS:g} FPS ({threads_text(main_threads)})",
                     "value": fps, "met": fps >= TARGET_BF16_FPS,
                     "note": "" if fps >= TARGET_BF16_FPS else why})
    rows.append({"target": f"overhead <= {TARGET_OVERHEAD} (fp32)", "value": main.overhead,
                 "met": main.overhead <= TARGET_OVERHEAD,
                 "note": WHY_OVERHEAD.format(crop=main.stages["crop"].p50_ms,
                                             decode=main.stages["decode_update"].p50_ms,
                                             outside=outside / main.frame.p50_ms)})
    return rows


# ---- onnxruntime's profiler ------------------------------------------------------------------


def summarize_profile(events: Sequence[dict[str, Any]], last_runs: int) -> dict[str, float]:
    """Milliseconds per run by op type, over the last ``last_runs`` runs of one session's
    profile (onnxruntime's trace events; the earlier runs are warm-up), largest first."""
    runs = sorted((e for e in events if e.get("cat") == "Session"
                   and e.get("name") == "model_run"), key=lambda e: e["ts"])
    if not runs or last_runs < 1:
        return {}
    kept = runs[-last_runs:]
    start = kept[0]["ts"]
    totals: Counter[str] = Counter()
    for e in events:
        if (e.get("cat") == "Node" and str(e.get("name", "")).endswith("_kernel_time")
                and e["ts"] >= start):
            totals[e.get("args", {}).get("op_name", "?")] += e["dur"]
    return {op: us / len(kept) / 1e3 for op, us in totals.most_common()}


def op_profile(
    model_dir: Path, threads: int, frames: Sequence[np.ndarray],
    box: tuple[float, float, float, float], runs: int, warmup: int = 2,
) -> dict[str, dict[str, float]]:
    """Per frame graph, ms per run by op type: the main configuration under the profiler.

    Separate sessions (the profiler slows every node a little), so no timed figure includes it.
    """
    config = SessionConfig(threads)
    engine = OnnxEngine(model_dir, config)
    with tempfile.TemporaryDirectory(prefix="mtt-profile-") as tmp:
        for name in FRAME_GRAPHS:
            opts = config.session_options()
            opts.enable_profiling = True
            opts.profile_file_prefix = str(Path(tmp) / name)
            engine.sessions[name] = ort.InferenceSession(
                str(model_dir / engine.manifest.graphs[name].file), sess_options=opts,
                providers=list(config.providers))
        FrameLoop(Tracker(engine), frames, [box]).run(runs, warmup)
        return {
            name: summarize_profile(
                json.loads(Path(engine.sessions[name].end_profiling()).read_text()), runs)
            for name in FRAME_GRAPHS
        }


# ---- Markdown ---------------------------------------------------------------------------------


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table; the first column left-aligned, the others right-aligned (numbers)."""
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def machine_line(machine: dict[str, Any], torch_version: str) -> str:
    shown = speed_flags_text(machine.get("cpu_flags") or [])
    return (f"{machine['cpu']} ({shown}), {machine['usable_cores']} cores, "
            f"{machine['platform']}; onnxruntime {machine['onnxruntime']}, OpenVINO "
            f"{machine.get('openvino') or 'not installed'}, torch {torch_version}, numpy "
            f"{machine['numpy']}, OpenCV {machine['opencv']}; {machine['date']}")


def _ms(result: BenchResult, stage: str | None = None) -> str:
    s = result.frame if stage is None else result.stages[stage]
    return f"{s.p50_ms:.1f} / {s.p90_ms:.1f}"


def busy_warning(report: dict[str, Any]) -> str:
    """A warning when other processes used the CPUs during the rounds (empty when quiet)."""
    shares = [r["other_processes_cpu_share"] for r in report["load_average"]["rounds"]
              if r.get("other_processes_cpu_share") is not None]
    worst = max(shares, default=0.0)
    if worst <= BUSY_SHARE:
        return ""
    return (f"**Warning: other processes used up to {worst:.0%} of the CPUs during the "
            "measurement. Every figure is noisy, the 2-thread ones most (a parallel op waits "
            "for its slowest thread); rerun on a quiet machine before quoting them.**")


def summary_markdown(report: dict[str, Any], results: dict[str, BenchResult]) -> str:
    """The README's table: the headline figures and the targets."""
    main_t = report["settings"]["threads"]
    comp = report["comparisons"]
    speed = comp["speedup_vs_reference"][str(main_t)]
    main = results["runtime"]
    rows = [
        (f"runtime FPS, 1 target, {threads_text(main_t)}, median frame", f"{main.fps:.2f}"),
        ("PyTorch reference FPS (same clip, same threads)", f"{speed['reference_fps']:.2f}"),
        ("runtime / reference speed", f"{speed['frame']:.2f} x"),
        ("overhead (frame time / graph time)", f"{main.overhead:.3f}"),
        (f"threads {THREADS[0]} -> {THREADS[-1]}, runtime FPS",
         " -> ".join(f"{v:.2f}" for v in comp["threads"]["runtime"]["fps"].values())),
        ("8 targets: batched / one by one (targets/s)",
         f"{comp['targets']['8']['batched_targets_per_s']:.2f} / "
         f"{comp['targets']['8']['one_by_one_targets_per_s']:.2f} = "
         f"{comp['targets']['8']['ratio']:.2f} x"),
        (f"best optimisation level ({comp['optimization']['best']}) vs disable",
         f"{comp['optimization']['best_vs_disable']:.2f} x"),
    ]
    on = comp.get("spinning_on")
    if on:
        rows.append(("spinning off (the default) / spinning on",
                     f"{on['shipped_vs_spinning']:.2f} x"))
    for p, figures in comp["precision"].items():
        if p == "fp32":
            continue
        rows.append((f"{p} FPS, {' / '.join(threads_text(t) for t in THREADS)}; vs fp32 at "
                     f"{threads_text(main_t)}",
                     " / ".join(f"{v:.2f}" for v in figures["fps"].values())
                     + f"; {figures['vs_fp32'][str(main_t)]:.2f} x"))
    network = "quarter-width" if report["settings"]["quick"] else "full-size"
    table = md_table((f"{network} network, seeded random weights", "figure"), rows)
    targets = md_table(("target", "measured", "met"),
                       [(t["target"], f"{t['value']:.2f}", "yes" if t["met"] else "no")
                        for t in report["targets"]])
    shares = [r["other_processes_cpu_share"] for r in report["load_average"]["rounds"]
              if r.get("other_processes_cpu_share") is not None]
    others = f"{max(shares):.0%}" if shares else "unknown"
    head = (f"Measured by `benchmarks/run_bench.py` ({report['settings']['mode']}, main "
            f"configuration at {threads_text(main_t)}, "
            f"{report['settings']['frames']} frames per configuration in "
            f"{report['settings']['rounds']} interleaved rounds; other processes used at most "
            f"{others} of the CPUs in any round) on: {report['machine_line']}.")
    if report["settings"]["quick"]:
        head += " **Quick smoke run: a quarter-width network; not the full-size figures.**"
    warning = busy_warning(report)
    return "\n\n".join([head, *([warning] if warning else []), table, targets])


def profile_markdown(profile: dict[str, dict[str, float]], top: int = 5) -> str:
    """Per graph, the ``top`` op types by time and the rest, in ms per frame and share."""
    rows = []
    for graph, ops in profile.items():
        total = sum(ops.values())
        if total <= 0:
            continue
        items = list(ops.items())
        shown = items[:top]
        rest = sum(ms for _, ms in items[top:])
        if rest > 0:
            shown.append((f"other ({len(items) - top} op types)", rest))
        rows += [(graph, op, f"{ms:.2f}", f"{ms / total:.1%}") for op, ms in shown]
    return md_table(("graph", "op type", "ms per frame", "share"), rows)


def _reference_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    s, comp = report["settings"], report["comparisons"]
    rows = []
    for t in THREADS:
        for engine in ("runtime", "reference"):
            r = results[config_name(t, s["threads"], engine)]
            rows.append((f"{engine}, {threads_text(t)}", _ms(r),
                         _ms(r, "temporal_correlation"), _ms(r, "mutual_transformer"),
                         f"{r.fps:.2f}"))
        sp = comp["speedup_vs_reference"][str(t)]
        rows.append((f"**runtime / reference speed, {threads_text(t)}**",
                     f"{sp['frame']:.2f} x", f"{sp['temporal_correlation']:.2f} x",
                     f"{sp['mutual_transformer']:.2f} x", ""))
    return ["## Runtime against the PyTorch reference tracker (p50 / p90 ms)",
            "Same clip, same thread count (`torch.set_num_threads` = onnxruntime's intra-op "
            "threads), same `Tracker` code around the network.",
            md_table(("", "frame", "temporal_correlation", "mutual_transformer", "FPS"), rows)]


def _stages_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    main = results["runtime"]
    rows = [(stage, f"{main.stages[stage].p50_ms:.2f}", f"{main.stages[stage].p90_ms:.2f}")
            for stage in STAGES]
    rows.append(("frame (end to end)", f"{main.frame.p50_ms:.2f}", f"{main.frame.p90_ms:.2f}"))
    return ["## Where a frame's time goes (runtime, 1 target, "
            f"{threads_text(report['settings']['threads'])}, level all)",
            md_table(("stage", "p50 ms", "p90 ms"), rows),
            f"Overhead (frame time / graph time, median per frame): **{main.overhead:.3f}** "
            f"(ratio of totals {main.overhead_mean:.3f}).",
            "## Where the graph time goes (onnxruntime's profiler, main configuration)",
            profile_markdown(report["op_profile_ms_per_frame"])]


def _scaling_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    comp, s = report["comparisons"], report["settings"]
    rows = []
    for engine in ("runtime", "reference"):
        th = comp["threads"][engine]
        rows.append((engine, *(f"{v:.2f}" for v in th["fps"].values()), f"{th['scaling']:.2f} x"))
    parts = ["## Threads (FPS, 1 target)",
             md_table(("", *(threads_text(t) for t in THREADS), "scaling"), rows)]
    rows = [(n, f"{v['batched_targets_per_s']:.2f}", f"{v['one_by_one_targets_per_s']:.2f}",
             f"{v['ratio']:.2f} x") for n, v in comp["targets"].items()]
    parts += [f"## Targets per frame ({threads_text(s['threads'])}; targets/s)",
              md_table(("targets", "batched", "one by one", "batched / one by one"), rows),
              "With 1 target both are the same call."]
    return parts


def _session_options_section(report: dict[str, Any],
                             results: dict[str, BenchResult]) -> list[str]:
    comp, s = report["comparisons"], report["settings"]
    opt = comp["optimization"]
    rows = [(level, _ms(results["runtime" if level == "all" else f"opt_{level}"]),
             f"{fps:.2f}", f"{fps / opt['fps']['disable']:.2f} x")
            for level, fps in opt["fps"].items()]
    parts = ["## onnxruntime graph optimisation level (1 target)",
             md_table(("level", "frame p50 / p90 ms", "FPS", "vs disable"), rows),
             f"Best: **{opt['best']}**, {opt['best_vs_disable']:.2f} x the unoptimised graphs "
             f"({opt['best_vs_all']:.2f} x the default `all`)."]
    on = comp.get("spinning_on")
    if on:
        rows = [("spinning off (SessionConfig's default)", _ms(results["runtime"]),
                 f"{results['runtime'].fps:.2f}",
                 f"{comp['speedup_vs_reference'][str(s['threads'])]['frame']:.2f} x"),
                ("spinning on", _ms(results["spin"]), f"{on['fps']:.2f}",
                 f"{on['speedup_vs_reference']:.2f} x")]
        parts += ["## onnxruntime intra-op spinning "
                  f"({threads_text(s['threads'])})",
                  "Each of the three sessions has its own intra-op thread pool; a pool that "
                  "spins after its run takes the cores from the next session's, so "
                  "`SessionConfig` sets `session.intra_op.allow_spinning = 0`:",
                  md_table(("", "frame p50 / p90 ms", "FPS", "vs reference"), rows),
                  f"Spinning off: **{on['shipped_vs_spinning']:.2f} x** spinning on."]
    return parts


def _precision_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    comp, s = report["comparisons"], report["settings"]
    if len(comp["precision"]) <= 1:
        return ["## Precision", report["openvino_missing"]] if report.get(
            "openvino_missing") else []
    rows = []
    for p, figures in comp["precision"].items():
        for t in THREADS:
            r = results[precision_name(p, t, s["threads"])]
            rows.append((f"{p}, {threads_text(t)}", _ms(r), _ms(r, "temporal_correlation"),
                         _ms(r, "mutual_transformer"), f"{r.fps:.2f}",
                         f"{figures['vs_fp32'][str(t)]:.2f} x",
                         f"{figures['vs_reference'][str(t)]:.2f} x"))
        rows.append((f"{p}, {N_BATCH} targets batched, {threads_text(s['threads'])}",
                     "", "", "", f"{figures[f'batched_{N_BATCH}_targets_per_s']:.2f} "
                     "targets/s", "", ""))
    auto = [f"at {threads_text(r['threads'])}: {c['precision']} on {c['backend']} "
            f"({c['decided_by']}: {c['reason']})"
            for r, c in ((results[name].config, c) for name, c in
                         report.get("auto_choices", {}).items())
            if r.get("targets", 1) == 1]
    return ["## Precision (p50 / p90 ms, 1 target unless said)",
            "fp32: onnxruntime; bf16: OpenVINO with inference precision bf16; int8: "
            "onnxruntime on the QDQ graphs that `mtt-export` writes (its default calibration "
            "frames; template_embed and mutual_transformer stay fp32); int8_openvino: the same "
            "graphs on OpenVINO; auto: what `--precision auto` chose.",
            md_table(("", "frame", "temporal_correlation", "mutual_transformer", "FPS",
                      "vs fp32", "vs reference"), rows),
            *(["auto chose " + "; ".join(auto) + "."] if auto else [])]


def _accuracy_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    accuracy = report.get("accuracy")
    if not accuracy:
        return []
    from benchmarks.variant_accuracy import markdown as accuracy_markdown

    return ["## Accuracy of each variant (the demo model)", accuracy_markdown(accuracy)]


def _counts_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    c = report["counts"]
    rows = [(f"{name} (paper)", f"{row['macs'] / 1e9:.2f} G",
             f"{2 * row['macs'] / 1e9:.2f} G", f"{row['params'] / 1e6:.2f} M")
            for name, row in sorted(c["paper"].items(), key=lambda kv: kv[0] != "TCTrack")]
    conv, true = c["paper_convention"], c["true"]
    rows.append(("MT-Track here, thop 0.1.1 (paper convention)", f"{conv['macs'] / 1e9:.2f} G",
                 f"{2 * conv['macs'] / 1e9:.2f} G", f"{conv['params'] / 1e6:.2f} M"))
    rows.append(("MT-Track here, true (graphs; all parameters)", f"{true['macs'] / 1e9:.2f} G",
                 f"{2 * true['macs'] / 1e9:.2f} G", f"{true['params'] / 1e6:.2f} M"))
    graphs = [(name, f"{g.macs / 1e9:.3f} G", f"{2 * g.macs / 1e9:.3f} G",
               f"{g.params / 1e6:.3f} M",
               "once per track" if g.gflops_per_s is None else f"{g.gflops_per_s:.1f}")
              for name, g in results["runtime"].graphs.items()]
    return ["## Counts (per-frame step, one target)",
            "The paper's \"FLOPs\" are thop's MACs; FLOPs here = 2 x MACs.",
            md_table(("", "MACs", "FLOPs", "params"), rows),
            md_table(("graph (true, from the manifest)", "MACs", "FLOPs", "params",
                      "achieved GFLOP/s"), graphs)]


def _targets_section(report: dict[str, Any], results: dict[str, BenchResult]) -> list[str]:
    notes = [f"- **{t['target']}**: {t['value']:.2f}, {'met' if t['met'] else 'missed'}."
             + (f" {t['note']}" if t["note"] else "") for t in report["targets"]]
    return ["## Targets", "\n".join(notes)]


_SECTIONS = (_reference_section, _stages_section, _scaling_section, _session_options_section,
             _precision_section, _accuracy_section, _counts_section, _targets_section)


def full_markdown(report: dict[str, Any], results: dict[str, BenchResult]) -> str:
    parts = ["# mtt benchmark", summary_markdown(report, results)]
    for section in _SECTIONS:
        parts += section(report, results)
    return "\n\n".join(parts) + "\n"


# ---- the run ----------------------------------------------------------------------------------


def update_readme(path: Path, summary: str) -> None:
    text = path.read_text()
    begin, end = text.find(README_BEGIN), text.find(README_END)
    if begin < 0 or end < begin:
        raise ValueError(f"{path} has no {README_BEGIN} ... {README_END} section to replace")
    new = text[: begin + len(README_BEGIN)] + "\n" + summary + "\n" + text[end:]
    write_text(path, new)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results",
                        help="folder for bench.json and bench.md (made if missing)")
    parser.add_argument("--frames", type=int, default=None,
                        help="timed frames per configuration (default 20; --quick 4)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="interleaved rounds the frames are split into (default 4; --quick 2)")
    parser.add_argument("--warmup", type=int, default=2,
                        help="untimed frames per configuration before the first round")
    parser.add_argument("--threads", type=int, default=THREADS[-1],
                        help=f"the main thread count (default {THREADS[-1]})")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: quarter-width network, few frames")
    parser.add_argument("--accuracy", type=Path, default=None, metavar="MODEL_DIR",
                        help="also score every variant of MODEL_DIR (trained weights: the "
                             "demo model) on uav-test and real")
    parser.add_argument("--readme", type=Path, default=None, metavar="FILE",
                        help=f"replace FILE's {README_BEGIN} ... {README_END} section")
    return parser


def _argument_error(args: argparse.Namespace, frames: int, rounds: int) -> str | None:
    """What is wrong with the arguments, checked before minutes of measuring (None: nothing)."""
    if frames < 1 or rounds < 1 or args.warmup < 0 or args.threads not in THREADS:
        return (f"--frames and --rounds must be >= 1, --warmup >= 0, --threads one of "
                f"{THREADS}")
    if args.accuracy is not None and not (args.accuracy / "manifest.json").is_file():
        return f"--accuracy {args.accuracy}: no manifest.json (not an exported model)"
    if args.readme is not None:
        try:
            text = args.readme.read_text()
        except OSError as exc:
            return f"cannot read {args.readme}: {exc.strerror}"
        if README_BEGIN not in text or README_END not in text:
            return f"{args.readme} has no {README_BEGIN} ... {README_END} section to replace"
    return None


@dataclass
class _Measured:
    """What one run measured, before it is turned into figures."""

    configs: list[Config]
    samples: dict[str, Samples]
    loads: list[Any]
    manifest: Manifest
    counts: dict[str, Any]
    profile: dict[str, dict[str, float]]
    with_openvino: bool
    auto_choices: dict[str, Any]  # per auto configuration: what auto chose and why


def _measure_all(model: Any, threads: int, frames: int, rounds: int, warmup: int,
                 log: Callable[[str], None]) -> _Measured:
    """Export ``model``, count it, quantize it, then time every configuration in rounds."""
    with tempfile.TemporaryDirectory(prefix="mtt-bench-") as tmp:
        model_dir = Path(tmp) / "model"
        log("exporting it")
        export_model(model, model_dir)
        manifest = load_manifest(model_dir)
        log("counting MACs and parameters (thop convention and true)")
        count_report = counts(model, seed=0, model_dir=model_dir)
        clip_frames, box = bench_clip(frames + warmup + rounds + 1, seed=0)
        with_openvino = importlib.util.find_spec("openvino") is not None
        calibration = default_calibration()
        log(f"quantizing to int8 (calibration: mtt-export's {len(calibration.frames)} frames)")
        quantize_model(model_dir, calibration.frames, source=calibration.record)

        trackers: dict[tuple[Any, ...], Tracker] = {}
        reference = reference_tracker(model)

        def make_tracker(c: Config) -> Tracker:
            if c.engine == "reference":
                return reference
            key = (c.threads, c.optimization, c.spinning, c.precision)
            if key not in trackers:  # one engine per thread count, level, spinning, precision
                trackers[key] = Tracker(config_engine(model_dir, c))
            return trackers[key]

        configs = plan(threads, with_openvino) + variant_plan(threads, with_openvino)
        log(f"{len(configs)} configurations, {frames} frames each in {rounds} rounds")
        samples, loads = measure(configs, make_tracker, clip_frames, box, frames, rounds,
                                 warmup, log)
        profile_runs = min(frames, 5)
        log(f"profiling the main configuration ({profile_runs} frames, onnxruntime's profiler)")
        profile = op_profile(model_dir, threads, clip_frames, box, profile_runs)
        choices = {}
        for c in configs:
            choice = precision_choice(make_tracker(c).engine) if c.precision == "auto" else None
            if choice is not None:
                choices[c.name] = choice.to_dict()
    return _Measured(configs, samples, loads, manifest, count_report, profile, with_openvino,
                     choices)


def _report(args: argparse.Namespace, width: float, frames: int, rounds: int,
            load_start: Any, m: _Measured,
            results: dict[str, BenchResult]) -> dict[str, Any]:
    machine = machine_info()
    comp = comparisons(results, args.threads)
    report: dict[str, Any] = {
        "format": "mtt-bench-suite-1",
        "settings": {"mode": "quick, quarter width" if args.quick else "full size",
                     "quick": args.quick, "width": width, "frames": frames, "rounds": rounds,
                     "warmup": args.warmup, "threads": args.threads,
                     "torch_threads": "set to each configuration's thread count",
                     "clip": "generated 640x360, seed 0", "weights": "seeded random, seed 0"},
        "machine": {**machine, "torch": torch.__version__},
        "machine_line": machine_line(machine, torch.__version__),
        "load_average": {"start": load_start, "rounds": m.loads[1:]},
        "comparisons": comp,
        "openvino_missing": None if m.with_openvino else (
            f"OpenVINO is not installed: no bf16 or int8 rows ({OPENVINO_EXTRA})."),
        "op_profile_ms_per_frame": m.profile,
        "auto_choices": m.auto_choices,
        "counts": {**m.counts, "graphs": {
            name: {"macs": g.macs, "params": g.params} for name, g in m.manifest.graphs.items()}},
        "configs": {name: {"config": r.config, **{k: v for k, v in r.to_dict().items()
                                                   if k not in ("machine", "units", "config")}}
                    for name, r in results.items()},
        "units": next(iter(results.values())).to_dict()["units"],
    }
    report["targets"] = check_targets(results, comp, args.threads, m.profile)
    return report


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    frames = args.frames or (4 if args.quick else 20)
    rounds = min(args.rounds or (2 if args.quick else 4), frames)
    problem = _argument_error(args, frames, rounds)
    if problem:
        print(f"{PROG}: error: {problem}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)

    def log(message: str) -> None:
        print(f"{PROG}: {message}", file=sys.stderr, flush=True)

    width = 0.25 if args.quick else 1.0
    load_start = load_average()
    log(f"load average {load_start}; building the {'quarter-width' if args.quick else 'full-size'}"
        " seeded random network")
    model = seeded_random_model(0, ModelConfig.scaled(width) if width != 1.0 else None)
    measured = _measure_all(model, args.threads, frames, rounds, args.warmup, log)
    results = summarize(measured.configs, measured.samples, measured.manifest)
    report = _report(args, width, frames, rounds, load_start, measured, results)
    if args.accuracy is not None:
        from benchmarks.variant_accuracy import measure as measure_accuracy

        report["accuracy"] = measure_accuracy(args.accuracy, log=log)
    markdown = full_markdown(report, results)
    write_text(args.out / "bench.json", json.dumps(report, indent=2) + "\n")
    write_text(args.out / "bench.md", markdown)
    print(markdown)
    if args.readme is not None:
        update_readme(args.readme, summary_markdown(report, results))
        log(f"updated {args.readme}")
    log(f"wrote {args.out / 'bench.json'} and {args.out / 'bench.md'}")
    return 0


def summarize(configs: Sequence[Config], samples: dict[str, Samples],
              manifest: Manifest) -> dict[str, BenchResult]:
    """Each configuration's pooled frames as a BenchResult."""
    out = {}
    for c in configs:
        config = {"name": c.name, **c.to_dict(), "frames": len(samples[c.name].frame)}
        out[c.name] = BenchResult.from_samples(samples[c.name], manifest, config)
    return out


if __name__ == "__main__":
    sys.exit(main())
