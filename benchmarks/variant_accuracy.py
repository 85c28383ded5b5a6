"""Success AUC of every precision variant of one model, on the same suites, beside fp32.

    python -m benchmarks.variant_accuracy MODEL_DIR [--suite uav-test --suite real]
                                          [--out DIR] [--workers N]

Each variant (fp32 on onnxruntime, bf16 on OpenVINO, int8 on onnxruntime and on OpenVINO, as
far as this machine and the folder have them) tracks every sequence through ``mtt-eval``'s
harness (``run_dataset``, scored by ``evaluate`` from the written result files), one engine
thread per worker. Prints a Markdown table with each AUC's difference from fp32 (a variant
holds the bound when no suite's AUC is more than ``AUC_BOUND`` below fp32's) and writes
``DIR/variant_accuracy.json``. MODEL_DIR should hold trained weights (the demo model): a random
network's AUC says nothing about how far a precision moves the boxes.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from mtt_runtime.atomic_output import write_text  # noqa: E402
from mtt_runtime.engines.auto_precision import Candidate as Variant  # noqa: E402
from mtt_runtime.engines.cpu_features import speed_flags_text  # noqa: E402
from mtt_runtime.engines.factory import make_engine  # noqa: E402
from mtt_runtime.engines.variants import variant_info  # noqa: E402
from mtt_runtime.evaluation.datasets import load_dataset  # noqa: E402
from mtt_runtime.evaluation.ope import evaluate, load_results  # noqa: E402
from mtt_runtime.evaluation.runner import run_dataset, run_fps  # noqa: E402
from mtt_runtime.evaluation.suite import ensure_suite  # noqa: E402
from mtt_runtime.manifest import load_manifest  # noqa: E402
from mtt_runtime.profiler.bench import machine_info  # noqa: E402

PROG = "variant_accuracy"
SUITES = ("uav-test", "real")
# The bound every variant is held to (make bench's tables say whether it holds): at most this
# far below fp32's AUC on each suite. Above fp32 is no loss of accuracy, so it is not bounded.
AUC_BOUND = 0.01



class _VariantTracker:
    def __init__(self, factory: VariantFactory) -> None:
        from mtt_runtime.tracker import Tracker

        engine = make_engine(factory.model_dir, factory.precision, threads=factory.threads,
                             backend=factory.backend)
        self._tracker = Tracker(engine)

    def init(self, frame: np.ndarray, box: tuple[float, float, float, float]) -> None:
        self._tracker.init(frame, box)

    def update(self, frame: np.ndarray) -> tuple[float, float, float, float]:
        return self._tracker.update(frame).box


@dataclass(frozen=True)
class VariantFactory:
    """MT-Track on ``model_dir`` at one precision on one backend (picklable, for workers)."""

    model_dir: str
    precision: str
    backend: str
    name: str = "MT-Track"
    threads: int = 1

    def __call__(self) -> _VariantTracker:
        return _VariantTracker(self)

    def shipped_folder(self) -> str | None:
        return self.model_dir

    def at_folder(self, folder: str) -> VariantFactory:
        return dataclasses.replace(self, model_dir=folder)


def variants(model_dir: Path) -> list[Variant]:
    """The variants this machine and folder have: fp32 always, bf16 and int8 on OpenVINO where
    it is installed, int8 where the folder holds int8 graphs."""
    openvino = importlib.util.find_spec("openvino") is not None
    has_int8 = variant_info(load_manifest(model_dir), "int8") is not None
    found = [Variant("fp32", "onnxruntime")]
    if openvino:
        found.append(Variant("bf16", "openvino"))
    if has_int8:
        found.append(Variant("int8", "onnxruntime"))
        if openvino:
            found.append(Variant("int8", "openvino"))
    return found


def score(model_dir: Path, variant: Variant, suite: str, work: Path,
          workers: int | None) -> dict[str, Any]:
    """``variant``'s overall scores and FPS on ``suite``."""
    dataset = dataclasses.replace(load_dataset(ensure_suite(suite)), name=f"{suite} suite")
    results = work / f"{suite}-{variant.precision}-{variant.backend}"
    factory = VariantFactory(str(model_dir), variant.precision, variant.backend)
    run = run_dataset(dataset, factory, results, workers=workers, progress=False)
    scored = run.scored(dataset)
    evaluation = evaluate(variant.label, scored, load_results(results, scored),
                          fps=run_fps(run))
    overall = evaluation.overall.scores()
    return {"success_auc": overall["success_auc"], "precision": overall["precision"],
            "fps": evaluation.fps, "sequences": len(scored.sequences),
            "skipped": sorted(run.skipped)}


def measure(model_dir: Path, suites: tuple[str, ...] = SUITES, workers: int | None = None,
            log: Any = print) -> dict[str, Any]:
    """Every variant on every suite, fp32 first; each AUC beside fp32's."""
    table: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="mtt-variants-") as tmp:
        for variant in variants(model_dir):
            for suite in suites:
                log(f"{PROG}: {variant.label} on {suite}")
                table.setdefault(variant.label, {})[suite] = score(
                    model_dir, variant, suite, Path(tmp), workers)
    fp32 = table["fp32 on onnxruntime"]
    for row in table.values():
        for suite, figures in row.items():
            figures["auc_vs_fp32"] = figures["success_auc"] - fp32[suite]["success_auc"]
    return {"model_dir": str(model_dir), "suites": list(suites), "bound": AUC_BOUND,
            "engine_threads": 1, "machine": machine_info(), "variants": table}


def markdown(report: dict[str, Any]) -> str:
    """The table: one row per variant, AUC and its difference from fp32 per suite, FPS."""
    suites = report["suites"]
    header = ["variant", *[f"`{s}` AUC (vs fp32)" for s in suites],
              *[f"`{s}` FPS" for s in suites], f"at most {report['bound']} below fp32"]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for label, row in report["variants"].items():
        # round() first: -0.0004 reads +0.000, not -0.000
        aucs = [f"{row[s]['success_auc']:.3f} ({round(row[s]['auc_vs_fp32'], 3) + 0.0:+.3f})"
                for s in suites]
        fps = [f"{row[s]['fps']:.1f}" if row[s]["fps"] else "n/a" for s in suites]
        within = all(row[s]["auc_vs_fp32"] >= -report["bound"] for s in suites)
        lines.append("| " + " | ".join([label, *aucs, *fps, "yes" if within else "no"]) + " |")
    m = report["machine"]
    return "\n".join([
        f"Success AUC of each variant of {report['model_dir']} (`uav*`: generated sequences; "
        "`real*`: real imagery), through mtt-eval's harness, 1 engine thread per worker, on "
        f"{m['cpu']} ({speed_flags_text(m['cpu_flags'])}), {m['usable_cores']} cores; FPS from "
        "the evaluation's workers sharing those cores.", "", *lines])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("model_dir", type=Path)
    parser.add_argument("--suite", action="append", dest="suites", default=None,
                        help=f"suite to score on (repeatable; default {', '.join(SUITES)})")
    parser.add_argument("--out", type=Path, default=None, help="folder for the JSON")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    if not (args.model_dir / "manifest.json").is_file():
        print(f"{PROG}: error: {args.model_dir}: no manifest.json", file=sys.stderr)
        return 2
    report = measure(args.model_dir, tuple(args.suites or SUITES), args.workers,
                     lambda message: print(message, file=sys.stderr, flush=True))
    text = markdown(report)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_text(args.out / "variant_accuracy.json", json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
