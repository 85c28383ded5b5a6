"""Command-line entry points of mtt_export: ``mtt-checkpoint``, ``mtt-export``, ``mtt-verify``."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from mtt_runtime.constants import parse_constant_options
from mtt_runtime.errors import InputError
from mtt_runtime.frontends.cli_support import (
    MttCommand,
    MttGroup,
    parse_box_option,
    user_errors,
)
from mtt_runtime.realdata.training import ASPECT_CHANGE_SHARE

from .checkpoint import (
    ARCHITECTURE_NAMES,
    CheckpointError,
    LoadedCheckpoint,
    LoadReport,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from .config import ModelConfig
from .model import tracking_constants
from .presets import PRESETS, preset_constants, presets_help


def _load(ckpt: Path, allow_partial: bool):
    if not allow_partial:
        return load_checkpoint(ckpt)
    model, report = load_checkpoint(ckpt, allow_partial=True)
    _print_partial(report)
    return model


def _print_partial(report: LoadReport) -> None:
    if report.initialised:
        click.echo(
            f"partial checkpoint: {len(report.initialised)} MT-Track-only tensors left at their "
            "initial values:", err=True,
        )
        for key in report.initialised:
            click.echo(f"  {key}", err=True)
    if report.ignored:
        click.echo(f"ignored {len(report.ignored)} tensors the network does not have:", err=True)
        for key in report.ignored:
            click.echo(f"  {key}", err=True)


# ---------------------------------------------------------------------------------------------
@click.group("mtt-checkpoint", cls=MttGroup,
             help="Make and inspect MT-Track checkpoints.")
def checkpoint_main() -> None:
    pass


@checkpoint_main.command("random")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--seed", default=0, show_default=True, help="Seed of every random weight.")
@click.option("--width", default=1.0, show_default=True,
              help="Channel width relative to the paper's network (1.0 = full size).")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@user_errors("mtt-checkpoint")
def random_command(out: Path, seed: int, width: float, force: bool) -> None:
    """Write a seeded random-weight checkpoint to OUT, for trying the tools untrained.

    Every weight is random (the same for the same seed) and batch-norm statistics are measured
    on generated crops, so all stages carry signal; it does not track anything in particular.

    \b
    Example:
      mtt-checkpoint random ckpt.pt --seed 0 && mtt-export ckpt.pt model/
    """
    from .random_init import seeded_random_model

    if not (0.05 <= width <= 4.0):
        raise InputError(f"--width {width}: must lie in 0.05..4")
    if out.parent and not out.parent.is_dir():
        raise InputError(f"folder does not exist: {out.parent}")
    if out.exists() and not force:
        raise InputError(f"{out} exists (use --force to replace it)")
    config = ModelConfig() if width == 1.0 else ModelConfig.scaled(width)
    save_checkpoint(seeded_random_model(seed, config), out)
    click.echo(f"wrote {out} (seed {seed}, width {width})")


@checkpoint_main.command("info")
@click.argument("ckpt", type=click.Path(path_type=Path))
@click.option("--allow-partial", is_flag=True,
              help="Accept a TCTrack-lineage checkpoint holding only the shared parts.")
@user_errors("mtt-checkpoint")
def info_command(ckpt: Path, allow_partial: bool) -> None:
    """Load CKPT, check every tensor, and print what it holds."""
    model = _load(ckpt, allow_partial)
    params = sum(p.numel() for p in model.parameters())
    click.echo(json.dumps({"checkpoint": str(ckpt), "params": params,
                           "config": model.config.to_dict()}))


# ---------------------------------------------------------------------------------------------
@click.command("mtt-export", cls=MttCommand)
@click.argument("ckpt", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--force", is_flag=True,
              help="Replace OUT if it holds an earlier export (and nothing else).")
@click.option("--no-check", is_flag=True,
              help="Skip the comparison of the graphs against PyTorch (not recommended).")
@click.option("--allow-partial", is_flag=True,
              help="Accept a TCTrack-lineage checkpoint holding only the shared parts.")
@click.option("--arch", type=click.Choice(["mtt", "tctrack"]), default=None,
              help="The checkpoint's network: MT-Track or TCTrack (default: the one its keys "
                   "show; a checkpoint of the other one is refused).")
@click.option("--check-frames", default=30, show_default=True,
              help="Frames of the generated clip the verification tracks.")
@click.option("--precision", default="int8", show_default=True,
              help="int8: the fp32 graphs and int8 graphs beside them, which precision auto "
                   "runs where they are faster; fp32: the fp32 graphs only (bf16 needs no "
                   "graphs of its own: it is chosen at run time).")
@click.option("--calibrate", type=click.Path(path_type=Path), default=None, metavar="DATA",
              help="int8 calibration frames: a video or a folder of images [default: "
                   "generated clips and, where make data fetched it, the real train split].")
@click.option("--calibrate-frames", default=64, show_default=True, metavar="N",
              help="At most N calibration frames, spread over DATA.")
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default=None,
              help="Start from a named set of tracking constants (mtt_export/presets.py); "
                   "--constant flags override its values. " + presets_help() + ".")
@click.option("--constant", "constants", multiple=True, metavar="NAME=VALUE",
              help="Set a tracking constant in the manifest (repeatable; over --preset's "
                   "value): penalty_k, "
                   "window_influence, lr (size smoothing), tau, min_size, motion_lead (0..1: how "
                   "far the search crop leads the target along its last step), search_per_step "
                   "(the search side is at least this many times the last step's length), "
                   "max_search_widening (... and at most this many times the usual side; 2), "
                   "camera_zoom (1: sizes follow the camera's zoom, measured on the "
                   "background), box_refine (1: each box moves toward a strong match of the "
                   "target's first-frame patch nearby), correlation_filter (1: each box's "
                   "centre moves to the clear peak of a filter learnt online on the target), "
                   "target_flow (1: each box moves to where the points inside it that move "
                   "unlike the background went, where it strays from them).")
@user_errors("mtt-export")
def export_main(ckpt: Path, out: Path, force: bool, no_check: bool, allow_partial: bool,
                arch: str | None, check_frames: int, precision: str, calibrate: Path | None,
                calibrate_frames: int, preset: str | None, constants: tuple[str, ...]) -> None:
    """Export checkpoint CKPT to three ONNX graphs and manifest.json in folder OUT.

    \b
    OUT/template_embed.onnx        (template crop, first search crop) -> initial state
    OUT/temporal_correlation.onnx  (search crop, state) -> correlation map, feature, state
    OUT/mutual_transformer.onnx    (correlation map, history) -> heads, history
    OUT/manifest.json              tensors, state bindings, constants, hashes, FLOPs
    OUT/*.int8.onnx                unless --precision fp32: temporal_correlation quantized,
                                   listed with its hash and calibration frames under the
                                   manifest's variants

    A TCTrack checkpoint (vision4robotics/TCTrack, as its training saves it) exports to the
    same three slots: the third holds TCTrack's temporal transformer and heads, and the
    manifest carries TCTrack's tracking constants and rules (its config.yaml).

    After writing, every graph is run in onnxruntime against the PyTorch model on random
    inputs and along a generated clip; the export fails (and leaves nothing) if any output
    differs by more than 1e-4 of its scale.

    \b
    Example:
      mtt-checkpoint random ckpt.pt && mtt-export ckpt.pt model/
      mtt-export tctrack.pth tctrack-model/ --arch tctrack
      mtt-export weights/demo.pt model/ --preset demo   # as make demo
      mtt-export weights/demo.pt model/ --preset demo --constant target_flow=0
    """
    from .export import ExportError, export_model, prepare_destination

    overrides = preset_constants(preset, {
        name: values[0] for name, (_, values) in parse_constant_options(constants).items()})
    calibration = _calibration(precision, calibrate, calibrate_frames)
    # Refused early, before the slow checkpoint load.
    prepare_destination(out, force, [p for p in (ckpt, calibrate) if p is not None])
    if check_frames < 2:
        raise InputError("--check-frames must be at least 2")
    if allow_partial and arch == "tctrack":
        raise InputError("--allow-partial fills MT-Track's own parts; it does not apply to "
                         "--arch tctrack")
    loaded = load_model(ckpt, arch, allow_partial)
    model = loaded.model
    if preset is not None and PRESETS[preset].architecture != loaded.architecture:
        meant = ARCHITECTURE_NAMES[PRESETS[preset].architecture]
        raise InputError(f"--preset {preset} is for {meant} checkpoints; {ckpt} holds "
                         f"{ARCHITECTURE_NAMES[loaded.architecture]}")
    try:  # validated like a manifest's, before any tracing or output
        if loaded.architecture == "tctrack":
            from .tctrack.settings import tctrack_constants

            tctrack_constants(model, **overrides)
        else:
            tracking_constants(model, **overrides)
    except (TypeError, ValueError) as exc:
        raise InputError(f"--constant: {exc}") from None
    _print_architecture(loaded, arch, allow_partial)
    if preset is not None:
        given = " ".join(f"{name}={value:g}" for name, value in overrides.items())
        click.echo(f"constants: {given} (preset {preset}; --constant over it)", err=True)
    if allow_partial:
        _print_partial(loaded.report)
    if loaded.architecture == "tctrack":
        if calibration is not None:
            click.echo("int8 graphs: MT-Track exports only; TCTrack's are fp32", err=True)
        _export_tctrack(model, out, force, no_check, check_frames, overrides)
        return
    verify = None
    result: dict = {}
    if not no_check:
        def verify(model, folder):  # noqa: F811 - the export calls this before renaming
            from .verify import verify_export

            frames, box = _check_clip(check_frames)
            try:
                result["diffs"] = verify_export(model, folder, frames, box, tau=_check_tau())
            except ValueError as exc:
                raise ExportError(f"verification failed: {exc}") from None

    finish = verify
    if calibration is not None:
        def finish(model, folder):  # noqa: F811 - verified first, then quantized, then renamed
            from .quantize import quantize_model

            if verify is not None:
                verify(model, folder)
            frames = calibration()
            result["calibration"] = frames.record
            result["int8"] = quantize_model(folder, frames.frames, progress=_progress,
                                            source=frames.record)

    manifest = export_model(model, out, force=force, verify=finish, progress=_progress,
                            constants=overrides)
    _print_summary(manifest, result.get("diffs"), out)
    if "int8" in result:
        _print_int8(result["int8"])
        click.echo(f"int8 calibration: {_calibration_text(result['calibration'])}")


def _calibration_text(record: dict) -> str:
    """One line on the frames the int8 graphs were calibrated on."""
    if "given" in record:
        return f"{record['frames']} frames of {record['given']}"
    seeds = ", ".join(str(c["seed"]) for c in record["generated"])
    real = record["real"]
    text = (f"{record['frames']} frames: {len(record['generated'])} generated clips (seeds "
            f"{seeds})")
    if real["files"]:
        return text + f", {len(real['files'])} files of make data's train split"
    return text + "; no real frames (make data's train split is missing: run make data)"


def _calibration(precision: str, data: Path | None, limit: int):
    """What makes the int8 calibration frames and their record (None for fp32): DATA's frames,
    read now so that every mistake is a one-line error before the export, or, without DATA,
    ``calibration.default_calibration`` when the graphs are there to calibrate."""
    if precision == "bf16":
        raise InputError("--precision bf16 needs no graphs of its own: export int8 or fp32 "
                         "and run with --precision bf16")
    if precision not in ("fp32", "int8"):
        raise InputError(f"--precision {precision!r}: one of int8, fp32")
    if precision == "fp32":
        if data is not None:
            raise InputError("--calibrate is for --precision int8")
        return None
    from .calibration import CalibrationSet, default_calibration

    if data is None:
        return default_calibration
    from .quantize import calibration_frames

    frames = calibration_frames(data, limit)
    given = CalibrationSet(frames, {"given": str(data), "frames": len(frames)})
    return lambda: given


def _print_int8(report) -> None:
    from .quantize import KEPT_FP32

    click.echo("int8 graphs (max |int8 - fp32| / max |fp32| on held-out calibration feeds):")
    for name, file in report.files.items():
        if name not in report.parity:
            click.echo(f"  {name:<22}fp32 ({file}: {KEPT_FP32.get(name, 'kept fp32')})")
            continue
        worst = max(report.parity[name].items(), key=lambda kv: kv[1])
        kept = ", ".join(report.fp32_nodes[name]) or "none"
        click.echo(f"  {name:<22}{file}: worst output {worst[0]} {worst[1]:.2e}; "
                   f"fp32 nodes: {kept}")


def _progress(message: str) -> None:
    click.echo(f"  {message} ...", err=True)


def _print_architecture(loaded: LoadedCheckpoint, asked: str | None, partial: bool) -> None:
    name = ARCHITECTURE_NAMES[loaded.architecture]
    if asked is not None:
        how = "as asked"
    elif partial:
        how = "--allow-partial loads into MT-Track"
    elif loaded.detected is not None:
        how = "detected from its keys"
    else:
        how = "not recognisable from its keys; --arch chooses"
    click.echo(f"architecture: {loaded.architecture} ({name}, {how})", err=True)


def _export_tctrack(model, out: Path, force: bool, no_check: bool, check_frames: int,
                    overrides: dict[str, float]) -> None:
    from .export import ExportError
    from .tctrack.export import export_tctrack

    result: dict = {}
    verify = None
    if not no_check:
        def verify(model, folder):  # noqa: F811 - the export calls this before renaming
            from .tctrack.verify import verify_tctrack_export

            frames, box = _check_clip(check_frames)
            try:
                result["diffs"] = verify_tctrack_export(model, folder, frames, box)
            except ValueError as exc:
                raise ExportError(f"verification failed: {exc}") from None

    manifest = export_tctrack(model, out, force=force, verify=verify, progress=_progress,
                              constants=overrides)
    _print_summary(manifest, result.get("diffs"), out)


def _check_clip(frames: int):
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    clip = generate_clip(ClipSpec(frames=frames, scale_change=0.2, distractor=True, seed=7))
    return clip.frames, tuple(float(v) for v in clip.boxes[0])


def _check_tau() -> float | None:
    # The clip check should exercise the memory update; with tau = 3.0 an untrained model never
    # updates it. A low tau makes the update fire on most frames (both engines see the same
    # decision, since the PyTorch outputs drive the trajectory).
    return 0.0


def _print_summary(manifest, diffs, out: Path) -> None:
    from mtt_export.graph_stats import format_macs

    per_graph = diffs.per_graph() if diffs is not None else {}
    click.echo(f"exported to {out}/ (opset {manifest.producer['opset']})")
    click.echo(f"{'graph':<22}{'MACs':>10}{'params':>10}{'max rel diff':>15}")
    for name, g in manifest.graphs.items():
        d = per_graph.get(name)
        shown = f"{d:.2e}" if d is not None else "not checked"
        click.echo(f"{name:<22}{format_macs(g.macs):>10}{g.params / 1e6:>9.3f}M{shown:>15}")
    if "region_of_interest" in per_graph:
        click.echo(f"{'region_of_interest':<22}{'':>20}{per_graph['region_of_interest']:>15.2e}")
    click.echo(f"per-frame step: {format_macs(manifest.total_macs())} MACs per target")


# ---------------------------------------------------------------------------------------------
@click.command("mtt-verify", cls=MttCommand)
@click.argument("ckpt", type=click.Path(path_type=Path))
@click.argument("model_dir", type=click.Path(path_type=Path))
@click.argument("video")
@click.option("--init", "init_box", required=True, help="Initial box x,y,w,h (0-based pixels).")
@click.option("--frames", "max_frames", type=int, default=None, help="Stop after N frames.")
@click.option("--tau", type=float, default=None, help="Memory threshold (default: manifest's).")
@click.option("--tolerance-px", default=0.5, show_default=True,
              help="Largest box corner difference that passes.")
@click.option("--allow-partial", is_flag=True,
              help="Accept a TCTrack-lineage checkpoint holding only the shared parts.")
@click.option("--arch", type=click.Choice(["mtt", "tctrack"]), default=None,
              help="The checkpoint's network: MT-Track or TCTrack (default: the one its keys "
                   "show); it must be the export's.")
@user_errors("mtt-verify")
def verify_main(ckpt: Path, model_dir: Path, video: str, init_box: str, max_frames: int | None,
                tau: float | None, tolerance_px: float, allow_partial: bool,
                arch: str | None) -> None:
    """Track VIDEO with the PyTorch reference (CKPT) and the runtime (MODEL_DIR) side by side.

    The reference for an MT-Track checkpoint is the runtime's own state machine on the PyTorch
    model; for a TCTrack checkpoint it is TCTrack's tracker (its TCTrackTracker written out) on
    the PyTorch model, so the runtime's crop and rules are checked too.

    \b
    Prints one JSON object on its last line:
      {"frames": F, "max_box_diff_px": D,
       "graphs": {NAME: {"max_abs_diff": E, "max_rel_diff": R}}}
    D is the largest box-corner difference between the two trackers (pixels); E and R are the
    largest difference of any output of each graph along the reference trajectory, absolute
    and relative to the output's largest magnitude. Exit code 1 when D is over --tolerance-px
    or any R over 1e-4.

    \b
    Example:
      mtt-verify ckpt.pt model/ clip.mp4 --init 300,160,48,32 --frames 200
      mtt-verify tctrack.pth tctrack-model/ clip.mp4 --init 300,160,48,32 --arch tctrack
    """
    from mtt_runtime.manifest import load_manifest

    from .verify import TOLERANCE, NotFiniteError, compare_tracks

    box = parse_box_option(init_box)
    if max_frames is not None and max_frames < 1:
        raise InputError("--frames must be at least 1")
    if allow_partial and arch == "tctrack":
        raise InputError("--allow-partial fills MT-Track's own parts; it does not apply to "
                         "--arch tctrack")
    manifest = load_manifest(model_dir)
    exported = manifest.extra.get("architecture", "mtt")
    loaded = load_model(ckpt, arch, allow_partial)
    _print_architecture(loaded, arch, allow_partial)
    if allow_partial:
        _print_partial(loaded.report)
    if loaded.architecture != exported:
        raise InputError(f"{ckpt} holds {loaded.architecture}, but {model_dir} is an export of "
                         f"{exported}")
    model = loaded.model
    _check_same_network(ckpt, model, model_dir, manifest.model_config)
    try:
        report = compare_tracks(model, model_dir, video, box, max_frames=max_frames, tau=tau)
    except NotFiniteError as exc:
        raise InputError(str(exc)) from None
    click.echo(json.dumps(report))
    bad = report["max_box_diff_px"] > tolerance_px or any(
        g["max_rel_diff"] > TOLERANCE for g in report["graphs"].values()
    )
    sys.exit(1 if bad else 0)





def _check_same_network(ckpt: Path, model: Any, model_dir: Path, exported: dict) -> None:
    """One-line InputError unless the checkpoint's network has the shapes the export was made
    with (its model config against the manifest's): another width would only fail deep inside
    onnxruntime, and exit code 1 means boxes that differ."""
    from .tctrack.model import TCTrack

    if isinstance(model, TCTrack):
        from .tctrack.export import model_config

        config = model_config()
    else:
        config = model.config.to_dict()
    ours = json.loads(json.dumps(config))
    differ = [f"{key} {json.dumps(ours.get(key))} in the checkpoint, "
              f"{json.dumps(exported.get(key))} in the export"
              for key in sorted(set(ours) | set(exported)) if ours.get(key) != exported.get(key)]
    if differ:
        more = f" (and {len(differ) - 2} more)" if len(differ) > 2 else ""
        raise InputError(f"{ckpt} is not the network {model_dir} was exported from: "
                         f"{'; '.join(differ[:2])}{more}")


# ---------------------------------------------------------------------------------------------
def _share_option(flag: str, what: str, default: float = 0.0
                  ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A ``--...-share`` option of mtt-train: a share of the real training sequences."""
    return click.option(flag, type=float, default=default, show_default=True,
                        help=f"Of the real sequences, {what}")


@click.command("mtt-train", cls=MttCommand)
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--steps", default=2000, show_default=True, help="SGD steps.")
@click.option("--batch", default=16, show_default=True, help="Samples per step.")
@click.option("--width", default=0.25, show_default=True,
              help="Channel width relative to the paper's network (1.0 = full size).")
@click.option("--seed", default=0, show_default=True)
@click.option("--lr-start", default=1e-2, show_default=True)
@click.option("--lr-end", default=1e-3, show_default=True)
@click.option("--stop-after", type=int, default=None,
              help="Stop after this many steps of the --steps schedule.")
@click.option("--resume/--no-resume", default=True, show_default=True,
              help="Continue from OUT/resume.pt if it exists.")
@click.option("--init-from", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Start from this checkpoint's weights (fine-tuning an earlier run with a "
                   "new schedule); its width must equal --width.")
@click.option("--mix", type=click.Choice(["base", "uav"]), default="base", show_default=True,
              help="Generated training sequences: base (moving targets, pan, a similar object, "
                   "partial occlusion) or uav (adds tiny targets, blur, low resolution, "
                   "darkness, aspect change, full occlusion and leaving the view).")
@click.option("--crops", type=click.Choice(["tracking", "centred"]), default="tracking",
              show_default=True,
              help="Where search crops sit: around the previous frame's target, as tracking "
                   "puts them (the network learns the motion), or on each frame's own target.")
@click.option("--scale-jitter", type=float, default=0.15, show_default=True,
              help="Search crop scale error: each crop side is multiplied by exp(U(-J, J)). "
                   "Wide jitter (0.4) makes the network measure the target's size instead of "
                   "taking the crop's.")
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16"]), default="auto",
              show_default=True,
              help="auto: bf16 autocast where the CPU has native bf16 (AVX512-BF16 or AMX; "
                   "about half the step time), else fp32. The log says which ran.")
@click.option("--real-share", type=float, default=0.0, show_default=True,
              help="Share of the training sequences made of real imagery (make data's train "
                   "split): real cut-outs over real photographs and video frames, a moving "
                   "camera.")
@click.option("--still-share", type=float, default=0.0, show_default=True,
              help="Share of still pairs: one real photograph seen twice, the second view "
                   "under a random similarity and photometric change.")
@_share_option("--large-target-share",
               "the share that shows a large target (a fifth to two thirds of the short side) "
               "in a 176x144 frame, where the search crop reaches far past the frame.")
@_share_option("--aspect-change-share",
               "the share whose target changes its aspect over the clip, as an object that "
               "turns.", default=ASPECT_CHANGE_SHARE)
@_share_option("--recolour-share",
               "the share whose target and ground each take their own colour cast "
               "(per-channel gains): the same objects under other light.")
@_share_option("--camouflage-share",
               "the share whose target's mean colour moves 40 to 90 % of the way to its "
               "ground's: targets hard to tell from what surrounds them.")
@click.option("--train-only-sources/--no-train-only-sources", default=False, show_default=True,
              help="Draw the real sequences from the train-only packages as well (more "
                   "photographs; make data's summary lists them). Off replays the phases "
                   "trained before they were added.")
@click.option("--iou-weight", type=float, default=1.0, show_default=True,
              help="Weight of the box (IoU) loss; the classification and quality losses "
                   "weigh 1. Above 1 the training leans on the size answer.")
@click.option("--data-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Real imagery folder [default: $MTT_HOME/data, where make data puts it].")
@click.option("--data-worker/--no-data-worker", default=True, show_default=True,
              help="Cut the batches in a worker process while the network steps (the same "
                   "batches as in-process).")
@click.option("--bn-batches", type=int, default=0, show_default=True,
              help="When the run stops, replace every batch norm's running statistics by "
                   "their averages over this many further batches of the mix (0 keeps the "
                   "running averages, which follow the last few batches). With --stop-after 0 "
                   "that is all it does, e.g. to an --init-from checkpoint.")
@user_errors("mtt-train")
def train_main(out: Path, steps: int, batch: int, width: float, seed: int, lr_start: float,
               lr_end: float, stop_after: int | None, resume: bool, init_from: Path | None,
               mix: str, crops: str, scale_jitter: float, precision: str,
               real_share: float, still_share: float, large_target_share: float,
               aspect_change_share: float, recolour_share: float, camouflage_share: float,
               train_only_sources: bool, iou_weight: float, data_dir: Path | None,
               data_worker: bool, bn_batches: int) -> None:
    """Train MT-Track on generated sequences into OUT (model.pt, resume.pt, log.jsonl).

    Runs on the CPU; OUT/model.pt is a checkpoint mtt-export takes. Interrupt and rerun to
    resume.

    \b
    Example:
      mtt-train runs/demo --steps 2000 --width 0.25 && mtt-export runs/demo/model.pt model/
      mtt-train runs/tune --init-from runs/demo/model.pt --mix uav --steps 500
      mtt-train runs/bn --init-from runs/tune/model.pt --mix uav --stop-after 0 --bn-batches 200
    """
    from .train import TrainConfig, train

    if steps < 1 or batch < 1:
        raise InputError("--steps and --batch must be at least 1")
    if bn_batches < 0 or (stop_after is not None and stop_after < 0):
        raise InputError("--bn-batches and --stop-after must be at least 0")
    if stop_after == 0 and bn_batches == 0:
        raise InputError("--stop-after 0 trains nothing: add --bn-batches N to only recompute "
                         "the batch-norm statistics")
    if not (0.05 <= width <= 4.0):
        raise InputError(f"--width {width}: must lie in 0.05..4")
    cfg = TrainConfig(width=width, steps=steps, batch=batch, seed=seed, lr_start=lr_start,
                      lr_end=lr_end, mix=mix, crops=crops, scale_jitter=scale_jitter,
                      precision=precision, real_share=real_share, still_share=still_share,
                      large_target_share=large_target_share,
                      aspect_change_share=aspect_change_share,
                      recolour_share=recolour_share, camouflage_share=camouflage_share,
                      train_only_sources=train_only_sources, iou_weight=iou_weight,
                      data_dir=str(data_dir) if data_dir else "")
    start = _load(init_from, False) if init_from is not None else None
    train(cfg, out, resume=resume, log=lambda line: click.echo(line, err=True),
          stop_after=stop_after, init_from=start, data_worker=data_worker,
          bn_batches=bn_batches)
    click.echo(f"wrote {out / 'model.pt'}")
__all__ = ["checkpoint_main", "export_main", "train_main", "verify_main", "CheckpointError"]
