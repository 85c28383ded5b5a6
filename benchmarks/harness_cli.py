"""The command-line frame that the benchmark scripts share.

The harness scripts (rivals, tau ablation) track a dataset through :mod:`mtt_runtime.evaluation`
and write tables and plots, so they take the same options for where things are and go. Every
script reports a user's mistake the same way (one line on stderr, exit code 2) and writes its
set of result files together (``write_together``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

from mtt_runtime.errors import MttError

# A set of result files: file name -> a function that writes that file's content to a path.
FileWriters = dict[str, Callable[[Path], object]]


def harness_parser(prog: str, doc: str, work: str) -> argparse.ArgumentParser:
    """A parser with --cache, --model, --workers, --out, --work (default ``work``), --quiet."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, help="suite cache folder")
    parser.add_argument("--model", type=Path,
                        help="exported MT-Track model folder (default $MTT_MODEL, else the demo "
                             "model)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"),
                        help="where the tables and plots go (default: %(default)s)")
    parser.add_argument("--work", type=Path, default=Path(work),
                        help="result folders, one per tracker or setting (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def run_reporting_errors(prog: str, run: Callable[[argparse.Namespace], int],
                         args: argparse.Namespace) -> int:
    """``run(args)``; an :class:`MttError` becomes ``PROG: error: ...`` and exit code 2."""
    try:
        return run(args)
    except MttError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2


def write_together(out: Path, files: FileWriters) -> None:
    """Write every file to a hidden temp name in ``out``, then rename them all: a failure leaves
    the previous set whole (never a new table beside an old JSON). An unwritable ``out`` is a
    one-line :class:`MttError`."""
    staged = {name: out / f".{name}.tmp" for name in files}
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, write in files.items():
            write(staged[name])
        for name, tmp in staged.items():
            os.replace(tmp, out / name)
    except OSError as exc:
        for tmp in staged.values():
            with contextlib.suppress(OSError):  # absent, or out is no folder at all
                tmp.unlink()
        raise MttError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
