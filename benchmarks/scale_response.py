"""Size answer against search-crop scale error, for one or more checkpoints side by side.

    python -m benchmarks.scale_response weights/demo.pt [OTHER.pt ...] [--names a,b] \
        [--samples 48] [--windows generated|real|large] [--out benchmarks/results]

For each checkpoint, every search crop of 48 windows of training sequences (generated ones of
the uav mix; with --windows real, real-imagery ones of make data's train split; with large,
real ones with a large target in a 176x144 frame) is cut on the true target with its side
multiplied by exp(j), j in -0.4..0.4, and the table gives the median log(predicted / true) width
and height in the crop, and the slope of that against j (see ``mtt_export.scale_response``).
Near 0: the network measures the target. Near 0.5: it takes half its answer from the crop's
scale, which in tracking inflates or shrinks the box over frames. Writes
OUT/scale_response.md and .json (scale_response_real.* or scale_response_large.* for the real
windows).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from mtt_export.checkpoint import load_checkpoint
from mtt_export.scale_response import ScaleRow, scale_response, slope
from mtt_runtime.errors import InputError

from .harness_cli import run_reporting_errors, write_together

PROG = "scale_response.py"


WINDOW_TEXT = {"generated": "generated sequences of the uav training mix",
               "real": "real-imagery training sequences (make data's train split)",
               "large": "real-imagery training sequences with a large target in a 176x144 "
                        "frame (make data's train split)"}


def markdown(results: dict[str, list[ScaleRow]], samples: int, windows: str) -> str:
    jitters = [r.jitter for r in next(iter(results.values()))]
    head = " | ".join(f"j={j:+.1f} w / h" for j in jitters)
    lines = [
        "## Size answer against search-crop scale error",
        "",
        f"| checkpoint | {head} | slope |",
        "|---|" + "---:|" * (len(jitters) + 1),
    ]
    for name, rows in results.items():
        cells = " | ".join(f"{r.log_width:+.3f} / {r.log_height:+.3f}" for r in rows)
        lines.append(f"| {name} | {cells} | {slope(rows):+.2f} |")
    lines += [
        "",
        f"- Median log(predicted / true) size in the crop over {samples} windows of "
        f"{WINDOW_TEXT[windows]}, every search crop's side scaled by exp(j) around the true "
        "target.",
        "- Slope 0: the network measures the target. Slope 0.5: half of its size answer is the "
        "crop's scale, so in tracking a box error feeds on itself.",
        f"- Produced by `python -m benchmarks.scale_response --windows {windows}` (samples "
        f"{samples}).",
    ]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise InputError("--samples must be at least 1")
    names = args.names.split(",") if args.names else [Path(p).stem for p in args.checkpoints]
    if len(names) != len(args.checkpoints) or len(set(names)) != len(names):
        raise InputError("--names needs one distinct name per checkpoint")
    for path in args.checkpoints:  # all of them before the first slow one
        if not Path(path).is_file():
            raise InputError(f"{path}: no such checkpoint")
    results = {}
    for name, path in zip(names, args.checkpoints, strict=True):
        print(f"{name}: {path}", file=sys.stderr)
        results[name] = scale_response(load_checkpoint(path), samples=args.samples,
                                       windows=args.windows)
    document = {"samples": args.samples, "windows": args.windows, "checkpoints": {
        name: {"path": str(path), "slope": slope(rows),
               "rows": [dataclasses.asdict(r) for r in rows]}
        for (name, rows), path in zip(results.items(), args.checkpoints, strict=True)}}
    table = markdown(results, args.samples, args.windows)
    text = json.dumps(document, indent=1) + "\n"
    stem = "scale_response" if args.windows == "generated" else f"scale_response_{args.windows}"
    write_together(args.out, {f"{stem}.md": lambda p: p.write_text(table, "utf-8"),
                              f"{stem}.json": lambda p: p.write_text(text, "utf-8")})
    print(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="PyTorch checkpoints (.pt)")
    parser.add_argument("--names", help="comma-separated table names (default: file stems)")
    parser.add_argument("--samples", type=int, default=48, help="windows (default: 48)")
    parser.add_argument("--windows", choices=sorted(WINDOW_TEXT), default="generated",
                        help="which training sequences the windows come from (default: "
                             "%(default)s; real and large need make data)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"),
                        help="where the table goes (default: %(default)s)")
    return run_reporting_errors(PROG, run, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
