"""What searching for a lost target costs: frames held and frames searched, side by side.

    python -m benchmarks.search_speed MODEL_DIR [--suite uav-lt] [--threads 2] [--rounds 3]
                                      [--tiles 8,12]

Runs every sequence of a suite with absences through one tracker with the presence rule on
(``--constant presence=1`` over the model's manifest), timing each frame, and reports the
median frames per second over the frames the target was held and over those it was searched
for (``search_tiles`` crops a frame), with the machine (CPU and the flags that matter).
Rounds alternate so both kinds of frame share the machine's state; with ``--tiles``, one
tracker per crop count runs in each round, in turn, so their rates compare side by side.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass, field

from mtt_runtime.engines.cpu_features import speed_flags_text
from mtt_runtime.errors import InputError, ModelError
from mtt_runtime.evaluation.datasets import load_dataset
from mtt_runtime.evaluation.suite import ensure_suite
from mtt_runtime.frontends.video import open_source
from mtt_runtime.profiler.bench import machine_info
from mtt_runtime.tracker import Tracker


def _timed(tracker: Tracker, frames: list, box: tuple[float, ...]
           ) -> tuple[list[float], list[float]]:
    """(seconds of each held frame, seconds of each searched frame) over one sequence."""
    held, searched = [], []
    tracker.init(frames[0], box)
    for frame in frames[1:]:
        presence = tracker.states[0].presence
        was_lost = presence is not None and not presence.present
        start = time.perf_counter()
        tracker.update(frame)
        (searched if was_lost else held).append(time.perf_counter() - start)
    return held, searched


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.search_speed",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="exported model folder")
    parser.add_argument("--suite", default="uav-lt-val", help="a suite with absences")
    parser.add_argument("--sequences", type=int, default=4, help="its first N sequences")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--tiles", default="",
                        help="comma-separated search_tiles values to time in turn (default: "
                             "the model's)")
    args = parser.parse_args(argv)
    try:
        tiles = [int(t) for t in args.tiles.split(",") if t.strip()]
    except ValueError:
        print(f"search_speed: error: --tiles {args.tiles!r} is not a list of counts",
              file=sys.stderr)
        return 2
    try:
        settings = [{"presence": 1, "search_tiles": t} for t in tiles] or [{"presence": 1}]
        trackers = [Tracker(args.model, threads=args.threads, constants=constants)
                    for constants in settings]
        sequences = load_dataset(ensure_suite(args.suite)).sequences[:args.sequences]
        clips = []
        for seq in sequences:
            with open_source(str(seq.source)) as source:
                clips.append(([f.image for f in source], tuple(seq.ground_truth()[0])))
    except (InputError, ModelError, ValueError) as exc:
        print(f"search_speed: error: {exc}", file=sys.stderr)
        return 2
    rates = [_Rates() for _ in trackers]
    for _ in range(args.rounds):
        for tracker, rate in zip(trackers, rates, strict=True):
            rate.add_round(tracker, clips)
    info = machine_info()
    flags = speed_flags_text(info["cpu_flags"])
    print(f"machine: {info['cpu']}, {info['usable_cores']} usable cores; {flags}; "
          f"threads {args.threads}")
    print(f"model: {args.model}; suite {args.suite}, {len(clips)} sequences; median frame, "
          f"median of {args.rounds} rounds")
    for tracker, rate in zip(trackers, rates, strict=True):
        held = statistics.median(rate.held_fps)
        line = (f"search_tiles {tracker.constants.search_tiles:3d}: held {held:6.1f} FPS "
                f"({rate.held_frames} frames a round)")
        if rate.searched_fps:
            searched = statistics.median(rate.searched_fps)
            line += (f", searched {searched:6.1f} FPS ({rate.searched_frames} frames a round; "
                     f"{searched / held:.2f} of the held rate)")
        else:
            line += ", searched: none (the target was never lost)"
        print(line)
    return 0


@dataclass
class _Rates:
    """One tracker's frame rates, a value per round."""

    held_fps: list[float] = field(default_factory=list)
    searched_fps: list[float] = field(default_factory=list)
    held_frames: int = 0
    searched_frames: int = 0

    def add_round(self, tracker: Tracker, clips: list) -> None:
        held, searched = [], []
        for frames, box in clips:
            h, s = _timed(tracker, frames, box)
            held += h
            searched += s
        self.held_fps.append(1.0 / statistics.median(held))
        self.held_frames = len(held)
        if searched:
            self.searched_fps.append(1.0 / statistics.median(searched))
        self.searched_frames = len(searched)


if __name__ == "__main__":
    sys.exit(main())
