"""What the four aids cost on a huge target: time per frame and the state they keep.

    python -m benchmarks.aids_large [--frames 6] [--rounds 3] [--width 3840 --height 2160]
        [--box 1500x1000]

A textured body (smoothed colour noise) of ``--box`` moves 12 px right and 6 px down a frame
over a still textured ground; the aids' chain (all four on, no network: the box it is given is
where the body was, as a network that lags would leave it) starts on the first frame and runs
``--frames`` more. Prints the median over rounds of the start's and a frame's milliseconds, the
bytes of the target's aid arrays as a snapshot holds them, how far the aids' box lies from the
body, and the machine (CPU and the flags that matter).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

from mtt_runtime.aids import active_aids
from mtt_runtime.aids.chain import AidChain
from mtt_runtime.engines.cpu_features import speed_flags_text
from mtt_runtime.profiler.bench import machine_info
from mtt_runtime.snapshot import aid_arrays

STEP = (12, 6)


@dataclass
class HeldTarget:
    """A held target as the chain reads it (``aids.base.TrackedTarget``)."""

    center: np.ndarray
    size: np.ndarray
    velocity: np.ndarray
    background: Any
    aids: dict


def _smooth_noise(seed: int, wh: tuple[int, int]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (max(1, wh[1] // 4), max(1, wh[0] // 4), 3), dtype=np.uint8)
    return cv2.resize(cv2.GaussianBlur(small, (5, 5), 0), wh, interpolation=cv2.INTER_LINEAR)


def _round(frames: list[np.ndarray], centers: list[np.ndarray], size: np.ndarray
           ) -> tuple[float, float, int, float]:
    """(start ms, median frame ms, state bytes, last box's distance from the body in px)."""
    chain = AidChain(active_aids(SimpleNamespace(camera_zoom=1, correlation_filter=1,
                                                 target_flow=1, box_refine=1)))
    t0 = time.perf_counter()
    background, (states,) = chain.start(frames[0], [(centers[0], size)])
    start = time.perf_counter() - t0
    target = HeldTarget(centers[0], size, np.zeros(2), background, states)
    times = []
    for k in range(1, len(frames)):
        t0 = time.perf_counter()
        seen = chain.before_crop(frames[k], [target])
        # The network's box left where the body was on the last frame.
        out_c, out_s, out_states = chain.after_decode(frames[k], [target], seen,
                                                      [centers[k - 1]], [size], 4.0)
        times.append(time.perf_counter() - t0)
        target = HeldTarget(out_c[0], out_s[0], out_c[0] - target.center, seen.background,
                         out_states[0])
    state_bytes = sum(a.nbytes for a in aid_arrays(target.background, target.aids).values())
    miss = float(np.hypot(*(target.center - centers[-1])))
    return 1e3 * start, 1e3 * statistics.median(times), state_bytes, miss


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.aids_large",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--width", type=int, default=3840)
    parser.add_argument("--height", type=int, default=2160)
    parser.add_argument("--box", default="1500x1000", help="the body's WxH in pixels")
    args = parser.parse_args(argv)
    try:
        bw, bh = (int(v) for v in args.box.lower().split("x"))
    except ValueError:
        print(f"aids_large: --box {args.box!r} is not WxH", file=sys.stderr)
        return 2
    last = (args.width // 2 - bw // 2 + STEP[0] * args.frames,
            args.height // 2 - bh // 2 + STEP[1] * args.frames)
    if (min(bw, bh, args.frames, args.rounds) < 1 or last[0] + bw > args.width
            or last[1] + bh > args.height):
        print("aids_large: the body must stay inside the frame over --frames "
              "(and every count be at least 1)", file=sys.stderr)
        return 2
    ground = _smooth_noise(1, (args.width, args.height))
    body = _smooth_noise(2, (bw, bh))
    frames, centers = [], []
    for k in range(args.frames + 1):
        x = args.width // 2 - bw // 2 + STEP[0] * k
        y = args.height // 2 - bh // 2 + STEP[1] * k
        frame = ground.copy()
        frame[y:y + bh, x:x + bw] = body
        frames.append(frame)
        centers.append(np.array([x + (bw - 1) / 2, y + (bh - 1) / 2]))
    size = np.array([float(bw), float(bh)])
    rounds = [_round(frames, centers, size) for _ in range(args.rounds)]
    start = statistics.median(r[0] for r in rounds)
    frame_ms = statistics.median(r[1] for r in rounds)
    machine = machine_info()
    print(f"{bw}x{bh} box on {args.width}x{args.height} frames: start {start:.1f} ms, "
          f"a frame {frame_ms:.1f} ms, state {rounds[-1][2]} bytes, box {rounds[-1][3]:.1f} px "
          f"from the body after {args.frames} frames")
    print(f"(median of {args.rounds} rounds; {machine['cpu']}: "
          f"{speed_flags_text(machine['cpu_flags'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
