"""The paper's threshold analysis on our suite: the memory update off, and tau at 1 to 5.

Every setting tracks the whole suite through the runtime (the same harness, protocol and scoring
as ``mtt-eval``), with the model's tau replaced. "off" (``Tracker(memory_update=False)``): the
template memory keeps the first frame's descriptor for the whole sequence. Beside precision at
20 px, normalised precision and success AUC, the table gives how often the tau rule fired (memory
updates per tracked frame), which says whether a threshold means anything for these weights:
a frame's confidence is ``(softmax fg + quality logit) / 2`` (model-spec), so its scale depends
on how large the trained quality logits are.

    python -m benchmarks.tau_ablation --suite uav --model MODEL_DIR [--out benchmarks/results]
    python -m benchmarks.tau_ablation --suite uav --taus off,1,1.1,1.2,2,3
    python -m benchmarks.tau_ablation --suite uav --backend ray --address HEAD:PORT

Every setting's sequences are tasks of one run (:func:`mtt_runtime.evaluation.sweep.run_sweep`),
on the local pool or on Ray.

Writes OUT/tau_ablation.md, OUT/tau_ablation.json and OUT/tau_ablation.png (precision and
success AUC against tau, "off" as a dashed line); result files go to --work.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.errors import MttError, finite_number
from mtt_runtime.evaluation.datasets import load_dataset
from mtt_runtime.evaluation.ope import json_number
from mtt_runtime.evaluation.runner import MttFactory, memory_update_rate
from mtt_runtime.evaluation.suite import ensure_suite
from mtt_runtime.evaluation.sweep import SweepPoint, run_sweep
from mtt_runtime.manifest import load_manifest

from .harness_cli import (
    FileWriters,
    backend_from_args,
    harness_parser,
    run_reporting_errors,
    write_together,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PROG = "tau_ablation.py"
DEFAULT_TAUS = "off,1,2,3,4,5"


@dataclass(frozen=True)
class AblationRow:
    label: str  # "off" or the tau as given
    tau: float  # inf for off (no update ever)
    precision: float
    norm_precision: float
    success_auc: float
    update_rate: float | None  # memory updates per tracked frame


def parse_taus(text: str) -> list[tuple[str, float]]:
    """``off,1,2.5`` -> [("off", inf), ("1", 1.0), ("2.5", 2.5)]; one-line error otherwise."""
    out: list[tuple[str, float]] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if part == "off":
            out.append(("off", math.inf))
            continue
        # A tau no confidence beats is spelled 'off', not inf.
        out.append((part, finite_number(part, "--taus setting (a tau or 'off')")))
    if not out:
        raise MttError("--taus: no setting given")
    if len({value for _, value in out}) != len(out):
        raise MttError("--taus: a setting is given twice")
    return out


def ablation_markdown(rows: list[AblationRow], title: str, notes: list[str]) -> str:
    lines = [
        f"## {title}",
        "",
        "| Memory update | Precision (20 px) | Norm. precision (0.2) | Success AUC | "
        "Updates per frame |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        setting = "off" if r.label == "off" else f"tau = {r.label}"
        rate = "n/a" if r.update_rate is None else f"{r.update_rate:.3f}"
        lines.append(f"| {setting} | {r.precision:.3f} | {r.norm_precision:.3f} | "
                     f"{r.success_auc:.3f} | {rate} |")
    lines.append("")
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def ablation_figure(rows: list[AblationRow], title: str) -> Figure:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.0), dpi=100)
    axes = figure.add_subplot(1, 1, 1)
    finite = sorted((r for r in rows if math.isfinite(r.tau)), key=lambda r: r.tau)
    off = next((r for r in rows if not math.isfinite(r.tau)), None)
    for key, colour, name in (("precision", "#d62728", "Precision (20 px)"),
                              ("success_auc", "#1f77b4", "Success AUC")):
        if finite:
            axes.plot([r.tau for r in finite], [getattr(r, key) for r in finite], "o-",
                      color=colour, label=name)
        if off is not None:
            axes.axhline(getattr(off, key), color=colour, linestyle="--",
                         label=f"{name}, memory update off")
    axes.set_xlabel("Threshold tau")
    axes.set_ylabel("Score")
    axes.set_title(title)
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize=8)
    figure.tight_layout()
    return figure


def _write_results(out: Path, markdown: str, document: str, rows: list[AblationRow],
                   title: str) -> None:
    """The table, the JSON and (with matplotlib) the plot, written together."""
    files: FileWriters = {"tau_ablation.md": lambda p: p.write_text(markdown, encoding="utf-8"),
                          "tau_ablation.json": lambda p: p.write_text(document, encoding="utf-8")}
    try:
        figure = ablation_figure(rows, title)
    except ImportError:
        print(f"{PROG}: plot skipped: matplotlib is not installed", file=sys.stderr)
    else:
        files["tau_ablation.png"] = lambda p: figure.savefig(p, format="png")
    write_together(out, files)


def main(argv: list[str] | None = None) -> int:
    parser = harness_parser(PROG, __doc__, "eval_out/tau")
    parser.add_argument("--suite", default="uav", help="generated suite (default: %(default)s)")
    parser.add_argument("--taus", default=DEFAULT_TAUS,
                        help="comma-separated settings, 'off' or a tau (default: %(default)s)")
    return run_reporting_errors(PROG, _run, parser.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    settings = parse_taus(args.taus)  # before any tracking time is spent
    backend = backend_from_args(args)
    model_dir = resolve_model_dir(args.model)
    manifest = load_manifest(model_dir)
    root = ensure_suite(args.suite, args.cache)
    dataset = dataclasses.replace(load_dataset(root), name=f"{args.suite} suite")
    points = [
        SweepPoint((("tau", label),),
                   MttFactory(str(model_dir), tau if math.isfinite(tau) else None,
                              f"tau={label}", memory_update=math.isfinite(tau)),
                   args.work / f"tau_{label}")
        for label, tau in settings
    ]
    print(f"{PROG}: {len(points)} settings ({args.taus}) on the {args.backend} backend",
          file=sys.stderr)
    rows: list[AblationRow] = []
    skipped: list[str] = []
    for (label, tau), result in zip(settings, run_sweep(dataset, points, backend,
                                                        progress=not args.quiet), strict=True):
        scores = result.evaluation.overall.scores()
        rows.append(AblationRow(label, tau, scores["precision"], scores["norm_precision"],
                                scores["success_auc"], memory_update_rate(result.run)))
        skipped += [f"{label}: {name} ({error})" for name, error in result.run.skipped.items()]

    title = f"Memory-update threshold on the {dataset.name}"
    notes = [
        f"{len(dataset)} sequences, {sum(s.frames for s in dataset.sequences)} frames; model "
        f"{model_dir} (backbone channels {manifest.model_config.get('backbone_channels')}); "
        f"the model's own tau is {manifest.constants.tau}.",
        "off: the tau rule never fires; the memory keeps the first frame's descriptor.",
        "Updates per frame: memory updates / tracked frames (the rule is confidence > tau; a "
        "frame's confidence is (softmax fg + quality logit) / 2).",
        f"Made by: python -m benchmarks.tau_ablation --suite {args.suite} --taus {args.taus}",
    ]
    if skipped:  # scored on the sequences each setting tracked
        notes.append("Skipped after failing on every attempt: " + "; ".join(skipped) + ".")
    document = {
        "suite": args.suite,
        "model": str(model_dir),
        "rows": [{**{k: json_number(v) if isinstance(v, float) else v
                     for k, v in dataclasses.asdict(r).items()},
                  "tau": None if not math.isfinite(r.tau) else r.tau} for r in rows],
        "notes": notes,
    }
    _write_results(args.out, ablation_markdown(rows, title, notes),
                   json.dumps(document, indent=1) + "\n", rows, title)
    print(ablation_markdown(rows, title, notes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
