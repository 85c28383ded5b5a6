"""How far bf16 and int8 boxes drift from fp32 over a clip, and what that does to the scores.

    python -m benchmarks.precision_drift MODEL_DIR CLIP X,Y,W,H

MODEL_DIR needs int8 graphs (``mtt-export ... --precision int8 --calibrate DATA``) and OpenVINO
for the bf16 and OpenVINO rows; CLIP needs ``CLIP.gt.txt`` beside it (``mtt-clip`` writes one).
Per engine: the mean and largest distance of its box centres from the fp32 ones, and its
precision at 20 px and success AUC against the ground truth. One thread each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mtt_runtime.engines.factory import make_engine  # noqa: E402
from mtt_runtime.evaluation.scoring import score_sequence  # noqa: E402
from mtt_runtime.frontends.video import open_source, parse_box, read_boxes  # noqa: E402
from mtt_runtime.tracker import Tracker  # noqa: E402

VARIANTS = {
    "fp32, onnxruntime": {"precision": "fp32"},
    "fp32, OpenVINO": {"precision": "fp32", "backend": "openvino"},
    "bf16, OpenVINO": {"precision": "bf16"},
    "int8, onnxruntime": {"precision": "int8"},
    "int8, OpenVINO": {"precision": "int8", "backend": "openvino"},
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model_dir", type=Path)
    parser.add_argument("clip")
    parser.add_argument("init")
    args = parser.parse_args(argv)
    init = parse_box(args.init)
    with open_source(args.clip) as source:
        frames = [f.image for f in source]
    gt = read_boxes(args.clip + ".gt.txt")

    def centres(b: np.ndarray) -> np.ndarray:
        return b[:, :2] + b[:, 2:] / 2

    reference = None
    print("| engine | drift mean px | drift max px | precision@20px | success AUC |")
    print("|---|---:|---:|---:|---:|")
    for name, options in VARIANTS.items():
        tracker = Tracker(make_engine(args.model_dir, threads=1, **options))
        tracker.init(frames[0], init)
        boxes = np.array([init] + [tracker.update(f).box for f in frames[1:]])
        reference = boxes if reference is None else reference
        drift = np.hypot(*(centres(boxes) - centres(reference)).T)
        scores = score_sequence(boxes, gt[: len(boxes)])
        print(f"| {name} | {drift.mean():.2f} | {drift.max():.2f} | {scores['precision']:.3f} "
              f"| {scores['success_auc']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
