"""MT-Track's FLOPs and parameter figures: the paper's convention beside the true counts.

The paper's table ("FLOPs, #Params": TCTrack 4.51 G / 6.26 M, MT-Track 4.50 G / 6.10 M) gives
``thop`` 0.1.1 ``profile`` figures of the per-frame tracking step, search crop in, head maps out.
``thop`` counts only the module types it knows, so it misses TAdaConv's own weights (a functional
conv), the attention projections inside ``nn.MultiheadAttention`` and the correlation and
attention products: those figures undercount. This script reproduces that convention and sets the
true counts beside it: every parameter of the network, and, given an exported model folder, the
MACs counted from its two per-frame graphs (what speed depends on).

    python benchmarks/counts.py [--arch mtt|tctrack] [--seed 0] [--json [FILE]] [--model-dir DIR]

``--json FILE`` writes ``{"architecture", "paper_convention": {"macs", "params"}, "true":
{"params"[, "macs"]}, "paper": {...}}`` (``true.macs`` only with ``--model-dir``); ``--json``
alone prints that JSON instead of the table. ``--arch tctrack`` counts TCTrack's per-frame step
(``mtt_export.tctrack``), the paper's other row: thop sees the same modules there as in
TCTrack's own code, except TAdaConv's descriptor pooling, which is ``mean`` here and an
``AdaptiveAvgPool3d`` module there (0.65 M of thop's MACs).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import torch
from torch import Tensor, nn

from mtt_export.checkpoint import build_model
from mtt_export.model import SEARCH_SIZE, TEMPLATE_SIZE, MTTrack
from mtt_export.tctrack.model import TCTrack
from mtt_export.tctrack.random_init import build_tctrack

# The paper's table, per-frame tracking step (thop 0.1.1 convention).
PAPER = {
    "MT-Track": {"macs": 4.50e9, "params": 6.10e6},
    "TCTrack": {"macs": 4.51e9, "params": 6.26e6},
}
PROG = "counts.py"
ROWS = {"mtt": "MT-Track", "tctrack": "TCTrack"}


class TrackingStep(nn.Module):
    """One frame of tracking as one module: ``correlate`` then ``refine``, head maps out."""

    def __init__(self, model: MTTrack) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        search_crop: Tensor,
        state1: Tensor,
        state2: Tensor,
        template: Tensor,
        memory: Tensor,
        previous: Tensor,
        history: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        corr_map, _, _, _ = self.model.correlate(
            search_crop, state1, state2, template, memory, previous
        )
        cls, quality, loc, _ = self.model.refine(corr_map, history)
        return cls, quality, loc


class TCTrackStep(nn.Module):
    """TCTrack's ``track``: ``correlate`` then ``refine``, head maps out."""

    def __init__(self, model: TCTrack) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, search_crop: Tensor, state1: Tensor, state2: Tensor, template: Tensor,
        context: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        corr_map, _, _ = self.model.correlate(search_crop, state1, state2, template)
        cls, quality, loc, _ = self.model.refine(corr_map, context)
        return cls, quality, loc


def _step(model: MTTrack | TCTrack) -> nn.Module:
    return TCTrackStep(model) if isinstance(model, TCTrack) else TrackingStep(model)


def step_inputs(model: MTTrack | TCTrack, seed: int = 0) -> tuple[Tensor, ...]:
    """Inputs of one tracking step (batch 1): a random search crop and the state that
    ``embed_template`` makes from a random template crop and first search crop."""
    gen = torch.Generator().manual_seed(seed)

    def crop(size: int) -> Tensor:
        return torch.rand(1, 3, size, size, generator=gen) * 255

    with torch.no_grad():
        initial = model.embed_template(crop(TEMPLATE_SIZE), crop(SEARCH_SIZE))
    if isinstance(model, TCTrack):
        template, state1, state2, context = initial
        return crop(SEARCH_SIZE), state1, state2, template, context
    template, state1, state2, memory, previous, history = initial
    return crop(SEARCH_SIZE), state1, state2, template, memory, previous, history


def paper_convention_counts(model: MTTrack | TCTrack, seed: int = 0) -> tuple[int, int]:
    """``thop.profile`` (MACs, params) of the per-frame step, as the paper counted them.

    Profiles a deep copy: ``thop`` adds ``total_ops``/``total_params`` buffers to every module
    and removes them only from the module types it knows, so the caller's model stays untouched.
    """
    try:
        from thop import profile
    except ImportError:  # pragma: no cover - a dev dependency
        raise RuntimeError(
            "thop is not installed: pip install 'thop==0.1.1.post2209072238'"
        ) from None

    step = _step(copy.deepcopy(model)).eval()
    macs, params = profile(step, inputs=step_inputs(step.model, seed), verbose=False)
    return int(round(macs)), int(round(params))


def true_param_count(model: MTTrack | TCTrack) -> int:
    """Every parameter of the network (TAdaConv's and the attention projections included)."""
    return sum(p.numel() for p in model.parameters())


def true_macs(model_dir: str | Path, architecture: str = "mtt") -> int:
    """Per-frame MACs for one target counted from an export's graphs (its manifest.json):
    temporal_correlation + mutual_transformer. Raises ``MttError`` with one line if bad, or if
    the export is of another architecture than ``architecture``."""
    from mtt_runtime.errors import ModelError
    from mtt_runtime.manifest import load_manifest

    manifest = load_manifest(model_dir, check_hashes=False)
    exported = manifest.extra.get("architecture", "mtt")  # manifests before TCTrack: MT-Track
    if exported != architecture:
        raise ModelError(f"{model_dir} is an export of {ROWS.get(exported, exported)}, not "
                         f"{ROWS[architecture]} (--arch {exported})")
    return manifest.total_macs()


def counts(model: MTTrack | TCTrack, seed: int = 0, model_dir: str | Path | None = None) -> dict:
    """The JSON report: paper-convention MACs/params, true params (and MACs), the paper's."""
    macs, params = paper_convention_counts(model, seed)
    architecture = "tctrack" if isinstance(model, TCTrack) else "mtt"
    true: dict[str, int] = {"params": true_param_count(model)}
    if model_dir is not None:
        true["macs"] = true_macs(model_dir, architecture)
    return {
        "architecture": architecture,
        "paper_convention": {"macs": macs, "params": params},
        "true": true,
        "paper": {name: {k: int(v) for k, v in row.items()} for name, row in PAPER.items()},
    }


def markdown_table(report: dict) -> str:
    def g(macs: float | None) -> str:
        return "n/a (needs --model-dir)" if macs is None else f"{macs / 1e9:.3f} G"

    def m(params: float) -> str:
        return f"{params / 1e6:.3f} M"

    conv, true = report["paper_convention"], report["true"]
    ours = ROWS[report.get("architecture", "mtt")]
    rows = [
        (f"{name} (paper)", g(row["macs"]), m(row["params"]))
        for name, row in sorted(report["paper"].items(), key=lambda kv: kv[0] != "TCTrack")
    ]
    rows.append((f"{ours}, thop 0.1.1 (paper convention)", g(conv["macs"]), m(conv["params"])))
    rows.append((f"{ours}, true count", g(true.get("macs")), m(true["params"])))
    lines = ["| per-frame step, batch 1 | MACs | params |", "|---|---:|---:|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description="MT-Track's (or TCTrack's) MACs and parameters, in the paper's "
                               "convention and true."
    )
    parser.add_argument("--arch", choices=sorted(ROWS), default="mtt",
                        help="which network to count (default mtt)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the model's weights and the random crops (default 0)")
    parser.add_argument("--json", type=Path, nargs="?", const=Path("-"), default=None,
                        metavar="FILE",
                        help="also write the figures to FILE as JSON; without FILE, print the "
                             "JSON instead of the table")
    parser.add_argument("--model-dir", type=Path, default=None, metavar="DIR",
                        help="an exported model folder (manifest.json): add the true MACs")
    args = parser.parse_args(argv)

    from mtt_runtime.errors import MttError

    try:
        model = build_tctrack(args.seed) if args.arch == "tctrack" else build_model(seed=args.seed)
        report = counts(model, args.seed, args.model_dir)
    except MttError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if args.json == Path("-"):
        print(json.dumps(report, indent=2))
        return 0
    print(markdown_table(report))
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(report, indent=2) + "\n")
        except OSError as exc:
            print(f"{PROG}: error: cannot write {args.json}: {exc.strerror}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
