"""What runtime constants cost: one clip tracked at two settings of them, side by side.

    python -m benchmarks.constant_cost MODEL_DIR CLIP --init x,y,w,h \
        [--constant camera_zoom=0,1 [--constant box_refine=0,1]] [--rounds 3] [--threads 2]

Setting A takes every constant's first value, setting B its second; the other constants stay as
the model's manifest sets them. Both settings run on the same
decoded frames in alternating rounds; the median FPS of each and their ratio are printed with
the machine (CPU and the flags that matter), and beside them the process's CPU milliseconds a
frame (all its threads), which other processes on a shared machine disturb far less than the
wall clock.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from mtt_runtime.constants import parse_constant_options
from mtt_runtime.engines.cpu_features import speed_flags_text
from mtt_runtime.errors import InputError, ModelError
from mtt_runtime.frontends.cli_support import parse_box_option
from mtt_runtime.frontends.video import open_source
from mtt_runtime.profiler.bench import machine_info
from mtt_runtime.tracker import Tracker


def _fps(model: str, frames: list[np.ndarray], init: tuple[float, ...],
         setting: dict[str, float], threads: int) -> tuple[float, float]:
    """(frames per second, CPU milliseconds per frame) over the clip after its first frame."""
    tracker = Tracker(model, threads=threads, constants=setting)
    tracker.init(frames[0], init)
    start, cpu = time.perf_counter(), time.process_time()
    for frame in frames[1:]:
        tracker.update(frame)
    n = len(frames) - 1
    return n / (time.perf_counter() - start), 1e3 * (time.process_time() - cpu) / n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.constant_cost",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="exported model folder")
    parser.add_argument("clip", help="a video or a folder of frames")
    parser.add_argument("--init", required=True, help="first box x,y,w,h")
    parser.add_argument("--constant", action="append", metavar="NAME=A,B",
                        help="a tunable constant and its values in settings A and B "
                             "(repeatable; camera_zoom=0,1 when none is given)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    try:
        init = parse_box_option(args.init)
        options = parse_constant_options(args.constant or ["camera_zoom=0,1"], lists=True)
        for name, (_, values) in options.items():
            if len(values) != 2:
                raise InputError(f"--constant {name}: give two values, NAME=A,B")
        settings = [{name: values[k] for name, (_, values) in options.items()} for k in (0, 1)]
        with open_source(args.clip) as source:
            frames = [frame.image for frame in source]
        runs: list[list[tuple[float, float]]] = [[], []]
        for _ in range(args.rounds):
            for k, setting in enumerate(settings):
                runs[k].append(_fps(args.model, frames, init, setting, args.threads))
    except (InputError, ModelError) as exc:
        print(f"constant_cost: {exc}", file=sys.stderr)
        return 2
    a, b = (statistics.median(fps for fps, _ in r) for r in runs)
    cpu_a, cpu_b = (statistics.median(cpu for _, cpu in r) for r in runs)
    labels = [", ".join(f"{n} {v:g}" for n, v in setting.items()) for setting in settings]
    machine = machine_info()
    flags = speed_flags_text(machine["cpu_flags"])
    h, w = frames[0].shape[:2]
    print(f"A ({labels[0]}): {a:.1f} FPS; B ({labels[1]}): {b:.1f} FPS; ratio B/A {b / a:.3f}")
    print(f"CPU a frame: A {cpu_a:.2f} ms, B {cpu_b:.2f} ms; ratio A/B {cpu_a / cpu_b:.3f}")
    print(f"(median of {args.rounds} rounds, {len(frames) - 1} frames of {w}x{h}, "
          f"{args.threads} engine threads; {machine['cpu']}: {flags})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
