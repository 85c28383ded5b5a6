"""What ``camera_zoom`` costs: one clip tracked with the zoom off and on, side by side.

    python -m benchmarks.camera_zoom_cost MODEL_DIR CLIP --init x,y,w,h [--rounds 3] [--threads 2]

Both settings run on the same decoded frames in alternating rounds; the median FPS of each and
their ratio are printed with the machine (CPU and the flags that matter).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from mtt_runtime.cpu_features import speed_flags_text
from mtt_runtime.errors import InputError
from mtt_runtime.frontends.cli_support import parse_box_option
from mtt_runtime.frontends.video import open_source
from mtt_runtime.profiler.bench import machine_info
from mtt_runtime.tracker import Tracker


def _fps(model: str, frames: list[np.ndarray], init: tuple[float, ...], zoom: int,
         threads: int) -> float:
    tracker = Tracker(model, threads=threads, constants={"camera_zoom": zoom})
    tracker.init(frames[0], init)
    start = time.perf_counter()
    for frame in frames[1:]:
        tracker.update(frame)
    return (len(frames) - 1) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.camera_zoom_cost",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="exported model folder")
    parser.add_argument("clip", help="a video or a folder of frames")
    parser.add_argument("--init", required=True, help="first box x,y,w,h")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    try:
        init = parse_box_option(args.init)
    except InputError as exc:
        print(f"camera_zoom_cost: {exc}", file=sys.stderr)
        return 2
    with open_source(args.clip) as source:
        frames = [frame.image for frame in source]
    runs: dict[int, list[float]] = {0: [], 1: []}
    for _ in range(args.rounds):
        for zoom in runs:
            runs[zoom].append(_fps(args.model, frames, init, zoom, args.threads))
    off, on = (statistics.median(runs[z]) for z in (0, 1))
    machine = machine_info()
    flags = speed_flags_text(machine["cpu_flags"])
    h, w = frames[0].shape[:2]
    print(f"camera_zoom 0: {off:.1f} FPS; camera_zoom 1: {on:.1f} FPS; ratio {on / off:.3f}")
    print(f"(median of {args.rounds} rounds, {len(frames) - 1} frames of {w}x{h}, "
          f"{args.threads} engine threads; {machine['cpu']}: {flags})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
