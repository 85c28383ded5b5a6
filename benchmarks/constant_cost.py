"""What a runtime constant costs: one clip tracked with it at two values, side by side.

    python -m benchmarks.constant_cost MODEL_DIR CLIP --init x,y,w,h \
        [--constant camera_zoom=0,1] [--rounds 3] [--threads 2]

The other constants stay as the model's manifest sets them. Both settings run on the same
decoded frames in alternating rounds; the median FPS of each and their ratio are printed with
the machine (CPU and the flags that matter).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from mtt_runtime.constants import parse_constant_options
from mtt_runtime.cpu_features import speed_flags_text
from mtt_runtime.errors import InputError, ModelError
from mtt_runtime.frontends.cli_support import parse_box_option
from mtt_runtime.frontends.video import open_source
from mtt_runtime.profiler.bench import machine_info
from mtt_runtime.tracker import Tracker


def _fps(model: str, frames: list[np.ndarray], init: tuple[float, ...], name: str, value: float,
         threads: int) -> float:
    tracker = Tracker(model, threads=threads, constants={name: value})
    tracker.init(frames[0], init)
    start = time.perf_counter()
    for frame in frames[1:]:
        tracker.update(frame)
    return (len(frames) - 1) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.constant_cost",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="exported model folder")
    parser.add_argument("clip", help="a video or a folder of frames")
    parser.add_argument("--init", required=True, help="first box x,y,w,h")
    parser.add_argument("--constant", default="camera_zoom=0,1",
                        help="NAME=A,B: the tunable constant and its two values")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    try:
        init = parse_box_option(args.init)
        ((name, (_, values)),) = parse_constant_options((args.constant,), lists=True).items()
        if len(values) != 2:
            raise InputError(f"--constant {args.constant}: give two values, NAME=A,B")
        with open_source(args.clip) as source:
            frames = [frame.image for frame in source]
        runs: dict[float, list[float]] = {v: [] for v in values}
        for _ in range(args.rounds):
            for value in values:
                runs[value].append(_fps(args.model, frames, init, name, value, args.threads))
    except (InputError, ModelError) as exc:
        print(f"constant_cost: {exc}", file=sys.stderr)
        return 2
    off, on = (statistics.median(runs[v]) for v in values)
    machine = machine_info()
    flags = speed_flags_text(machine["cpu_flags"])
    h, w = frames[0].shape[:2]
    print(f"{name} {values[0]:g}: {off:.1f} FPS; {name} {values[1]:g}: {on:.1f} FPS; "
          f"ratio {on / off:.3f}")
    print(f"(median of {args.rounds} rounds, {len(frames) - 1} frames of {w}x{h}, "
          f"{args.threads} engine threads; {machine['cpu']}: {flags})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
