"""Compare two result folders on one dataset, sequence by sequence: is B better than A on the
suite as a whole, or did a few sequences flip?

    python -m benchmarks.paired --suite real-val --with phase7=ev7 --with phase8=ev8
        [--metric success_auc] [--metric precision] [--level 0.9] [--out FILE.md]

Each ``--with`` folder is an ``mtt-eval --out`` folder (or any pysot result folder) on the same
dataset. Prints B's mean minus A's, a bootstrap interval over sequences (both trackers'
sequences resampled together) and the sequences that moved most; ``--out`` also writes it to a
markdown file. Use it on the validation suites when choosing a checkpoint or a constant: with a
few dozen sequences, one target lost or held moves the suite's figure by a few hundredths.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mtt_runtime.errors import MttError
from mtt_runtime.evaluation.cli import parse_compare
from mtt_runtime.evaluation.ope import evaluate, load_results
from mtt_runtime.evaluation.paired import METRICS, paired_difference, paired_markdown

from .harness_cli import dataset_from_args, run_reporting_errors, scoring_parser, write_together

PROG = "python -m benchmarks.paired"


def main(argv: list[str] | None = None) -> int:
    parser = scoring_parser(PROG, __doc__)
    parser.add_argument("--with", dest="ran", action="append", default=[], metavar="NAME=DIR",
                        help="a result folder; give it twice, A first, then B")
    parser.add_argument("--metric", choices=METRICS, action="append", dest="metrics",
                        help="a per-sequence score compared, repeatable: one section each "
                             "(default: success_auc)")
    parser.add_argument("--level", type=float, default=0.9,
                        help="the bootstrap interval's coverage (default: %(default)s)")
    parser.add_argument("--shown", type=int, default=8,
                        help="how many of the largest moves to list (default: %(default)s)")
    parser.add_argument("--out", type=Path, help="also write the report to this markdown file")
    return run_reporting_errors(PROG, _run, parser.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    if len(args.ran) != 2:
        raise MttError(f"give --with twice (A, then B), got {len(args.ran)}")
    (name_a, folder_a), (name_b, folder_b) = (parse_compare(text) for text in args.ran)
    if name_a == name_b:
        raise MttError(f"--with names must differ (got {name_a} twice): write NAME=DIR")
    dataset = dataset_from_args(args)
    a = evaluate(name_a, dataset, load_results(folder_a, dataset))
    b = evaluate(name_b, dataset, load_results(folder_b, dataset))
    text = "\n".join(
        paired_markdown(paired_difference(a, b, metric, level=args.level), name_a, name_b,
                        dataset.name, shown=args.shown)
        for metric in args.metrics or ["success_auc"])
    if args.out is not None:
        write_together(args.out.parent, {args.out.name: lambda p: p.write_text(text, "utf-8")})
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
