"""The command-line frame that the benchmark scripts share.

The harness scripts (rivals, tau ablation) track a dataset through :mod:`mtt_runtime.evaluation`
and write tables and plots, so they take the same options for where things are and go. Every
script reports a user's mistake the same way (one line on stderr, exit code 2) and writes its
set of result files together (``write_together``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

from mtt_runtime.atomic_output import StagedFile, commit_all
from mtt_runtime.errors import MttError
from mtt_runtime.evaluation.backend import Backend
from mtt_runtime.evaluation.backend_factory import BACKENDS, make_backend
from mtt_runtime.evaluation.datasets import Dataset, load_dataset
from mtt_runtime.evaluation.suite import ensure_suite, suite_names

# A set of result files: file name -> a function that writes that file's content to a path.
FileWriters = dict[str, Callable[[Path], object]]


def harness_parser(prog: str, doc: str, work: str) -> argparse.ArgumentParser:
    """A parser with --cache, --model, --workers, --backend, --address, --out, --work (default
    ``work``), --quiet."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, help="suite cache folder")
    parser.add_argument("--model", type=Path,
                        help="exported MT-Track model folder (default $MTT_MODEL, else the demo "
                             "model)")
    parser.add_argument("--workers", type=int, default=None,
                        help="sequences at once (default: cores)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where sequences run (default: %(default)s; ray needs mtt[cluster])")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="with --backend ray: a running cluster's head (default: a local "
                             "Ray for the run)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"),
                        help="where the tables and plots go (default: %(default)s)")
    parser.add_argument("--work", type=Path, default=Path(work),
                        help="result folders, one per tracker or setting (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def add_dataset_arguments(parser: argparse.ArgumentParser) -> None:
    """DATASET (a folder) or --suite NAME, and --layout: what :func:`dataset_from_args` reads."""
    parser.add_argument("dataset", nargs="?", type=Path, help="dataset folder (or use --suite)")
    parser.add_argument("--suite", help=f"a generated suite ({', '.join(suite_names())})")
    parser.add_argument("--layout", help="force a dataset layout")


def scoring_parser(prog: str, doc: str) -> argparse.ArgumentParser:
    """A parser for a script that scores result folders on a dataset: the script's whole
    docstring as its help, DATASET or --suite, --layout and --cache."""
    parser = argparse.ArgumentParser(prog=prog, description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataset_arguments(parser)
    parser.add_argument("--cache", type=Path, help="suite cache folder")
    return parser


def backend_from_args(args: argparse.Namespace) -> Backend:
    """The backend --backend, --workers and --address name (checked, not started)."""
    return make_backend(args.backend, args.workers, args.address)


def dataset_from_args(args: argparse.Namespace) -> Dataset:
    """The dataset that DATASET or --suite names (a suite is rendered into --cache if needed)."""
    if (args.dataset is None) == (args.suite is None):
        raise MttError("give either DATASET or --suite NAME")
    root = ensure_suite(args.suite, args.cache) if args.suite else args.dataset
    dataset = load_dataset(root, args.layout)
    if args.suite:
        dataset = dataclasses.replace(dataset, name=f"{args.suite} suite")
    return dataset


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
    staged: list[StagedFile] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, write in files.items():
            staged.append(StagedFile(out / name, "--out"))
            write(staged[-1].tmp)
        commit_all(staged)
    except OSError as exc:
        for file in staged:
            file.discard()
        raise MttError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    except MttError:
        for file in staged:
            file.discard()
        raise
