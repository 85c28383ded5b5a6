"""``mtt-eval``: one-pass evaluation of MT-Track (and other trackers' results) on a dataset.

    mtt-eval DATASET_DIR [--model DIR] [--out DIR] [--compare [NAME=]RESULTS_DIR ...]
    mtt-eval --suite uav [--model DIR] [--out DIR] [--backend ray [--address HOST:PORT]]
    mtt-eval --suite uav-val --sweep --constant lr=0.05,0.08 [--model A --model B]

Writes into OUT: ``results/<sequence>.txt`` (pysot layout, one x,y,w,h line a frame),
``results/presence/<sequence>.txt`` (MT-Track's decision and presence score per frame,
:mod:`.presence_files`), ``summary.json`` (``{"overall": {"precision", "norm_precision",
"success_auc", ...}, "sequences": {NAME: {...}}, "attributes": {...}, "compared": {...},
"protocol": ..., "skipped": {NAME: reason}, ...}``), ``table.md`` (the trackers side by side,
overall and per attribute) and, with matplotlib, ``success.png``, ``precision.png`` and
``norm_precision.png``; the last four as one set, all or none. On a dataset whose ground truth
marks absent frames (NaN rows: the long-term suites, UAV123's), table.md adds the long-term
figures (:mod:`.longterm`: F-score, tracking precision and recall, absence detection,
re-acquisition after each return) and each tracker's summary entry their ``"longterm"``; a
--compare folder's presence files are read where it has them (none: always present).
Everything the user controls is checked before the first frame is tracked; a sequence that
cannot be read is skipped (with its reason), not fatal.
With ``--sweep``: ``OUT/<setting>/results/`` per setting and one table, ``sweep.md`` and
``sweep.json`` (:mod:`.sweep`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click
import numpy as np

from mtt_runtime.atomic_output import write_all
from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.engines.auto_precision import PrecisionChoice
from mtt_runtime.engines.factory import make_engine, precision_choice, preflight
from mtt_runtime.engines.precision import AUTO, PRECISION_CHOICES
from mtt_runtime.engines.threads import check_threads
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.cli_support import NUMBER, MttCommand, user_errors
from mtt_runtime.manifest import MANIFEST_NAME

from .backend import Backend
from .backend_factory import BACKENDS, make_backend
from .datasets import LAYOUT_ALIASES, LAYOUTS, Dataset, load_dataset
from .longterm import (
    LongTermEvaluation,
    evaluate_longterm,
    has_absences,
    longterm_markdown,
    longterm_title,
)
from .ope import TrackerEvaluation, evaluate, load_results, markdown_table, results_fps
from .presence_files import ReportedPresence, load_presence
from .runner import DatasetRun, MttFactory, memory_update_rate, run_dataset, run_fps
from .scoring import PROTOCOLS
from .suite import ensure_suite, suite_names
from .sweep import (
    SweepAxis,
    constant_axes,
    grid_points,
    model_axis,
    precision_axis,
    run_sweep,
    sweep_document,
    sweep_markdown,
)

PROG = "mtt-eval"
DEFAULT_OUT = "eval_out"


def parse_compare(text: str) -> tuple[str, Path]:
    """``NAME=DIR`` or ``DIR`` (named after the folder; a ``results`` folder after its parent)."""
    name, sep, rest = text.partition("=")
    if sep and name and "/" not in name and os.sep not in name:
        folder = Path(rest).expanduser()  # the shell leaves NAME=~/dir unexpanded
    else:
        name, folder = "", Path(text).expanduser()
    if not name:
        resolved = folder.resolve()
        name = resolved.parent.name if resolved.name == "results" else resolved.name
    return name, folder


def json_text(document: dict[str, Any]) -> str:
    return json.dumps(document, indent=1, allow_nan=False) + "\n"


def write_outputs(
    out: Path,
    dataset: Dataset,
    evaluations: list[TrackerEvaluation],
    extra: dict[str, Any],
    plots: bool,
    prefix: str = "",
    longterm: Sequence[LongTermEvaluation] = (),
) -> list[Path]:
    """summary.json, table.md and the plots for ``evaluations`` (the first is the primary),
    written together: a failure (a full disk) leaves the previous set whole. ``longterm``: the
    trackers' long-term figures, which table.md adds (their JSON is each evaluation's
    ``extra["longterm"]``)."""
    primary, others = evaluations[0], evaluations[1:]
    document = {
        **primary.to_json(),
        "dataset": dataset.name,
        "layout": dataset.layout,
        "root": str(dataset.root),
        "sequence_attributes": {s.name: list(s.attributes) for s in dataset.sequences},
        "skipped": dataset.skipped,
        **extra,
        "compared": {e.tracker: e.to_json() for e in others},
    }
    protocol = extra.get("protocol", PROTOCOLS[0])
    shown = "" if protocol == PROTOCOLS[0] else f", {protocol} protocol"
    table = markdown_table(evaluations,
                           f"OPE on {dataset.name} ({len(dataset)} sequences{shown})")
    if longterm:
        table += "\n" + longterm_markdown(
            longterm, longterm_title(dataset.name, len(dataset), longterm[0]))
    files: list[tuple[Path, str | bytes]] = [(out / f"{prefix}summary.json", json_text(document)),
                                             (out / f"{prefix}table.md", table)]
    if plots:
        from .plots import missing_hint, ope_plots

        hint = missing_hint()
        if hint:
            click.echo(f"{PROG}: {hint}", err=True)
        else:
            files += ope_plots(evaluations, out, dataset.name, prefix=prefix)
    return write_all(files)


@click.command(PROG, cls=MttCommand)
@click.argument("dataset_dir", required=False, type=click.Path(path_type=Path))
@click.option("--suite", help=f"Evaluate a generated suite instead ({', '.join(suite_names())}).")
@click.option("--cache", type=click.Path(path_type=Path),
              help="Where generated suites are kept (default $MTT_HOME/suites).")
@click.option("--layout", help="Force a layout: " + ", ".join([*LAYOUTS, *LAYOUT_ALIASES])
              + " (default: detected).")
@click.option("--sequences", help="Only these sequences (comma-separated names).")
@click.option("--model", "models", multiple=True, type=click.Path(path_type=Path),
              help="Exported model folder (default $MTT_MODEL, else the demo model); with "
                   "--sweep, repeatable.")
@click.option("--tau", type=NUMBER, help="Override the model's memory-update threshold.")
@click.option("--constant", "constant_items", multiple=True, metavar="NAME=V[,V...]",
              help="Override a tunable tracking constant for this run (repeatable); with "
                   "--sweep, each value is a setting.")
@click.option("--sweep", is_flag=True,
              help="Track every combination of the --model folders and --constant values; "
                   "write one table (sweep.md, sweep.json).")
@click.option("--backend", "backend_name", type=click.Choice(BACKENDS), default="local",
              show_default=True,
              help="Where sequences run: processes on this machine, or Ray tasks (needs "
                   "mtt[cluster]).")
@click.option("--address", metavar="HOST:PORT",
              help="With --backend ray: join the running cluster whose head is there (default: "
                   "start a local Ray for the run).")
@click.option("--protocol", type=click.Choice(PROTOCOLS), default=PROTOCOLS[0], show_default=True,
              help="How frames whose ground truth is NaN or has no area are scored: got10k "
                   "leaves them out of every score (the GOT-10k toolkit's UAV123 experiment); "
                   "pysot keeps every frame, as pysot's OPE benchmark does: such a frame is a "
                   "miss for success and a hit for precision (and precision scores a frame "
                   "by its centre only where the truth's centre has x and y > 0).")
@click.option("--name", "tracker_name", default="MT-Track", show_default=True,
              help="Our tracker's name in tables and plots.")
@click.option("--out", type=click.Path(path_type=Path), default=DEFAULT_OUT, show_default=True,
              help="Output folder. Result files there from an earlier run over other "
                   "sequences are kept, with a note.")
@click.option("--workers", type=click.IntRange(min=1),
              help="Sequences at once (default: one per core; with --address, the cluster's "
                   "CPUs).")
@click.option("--threads", type=int, default=1, show_default=True,
              help="Engine threads in each process, at most the usable cores.")
@click.option("--precision", default="fp32", show_default=True,
              help=f"Network precision: {' | '.join(PRECISION_CHOICES)} (auto: the fastest "
                   "variant this CPU runs natively and the model holds, measured once before "
                   "the run; bf16 runs on OpenVINO; int8 needs the model's int8 graphs); with "
                   "--sweep, a list: fp32,bf16.")
@click.option("--compare", multiple=True, metavar="[NAME=]DIR",
              help="Score another tracker's result folder (<sequence>.txt files) beside ours; "
                   "repeatable.")
@click.option("--no-track", is_flag=True,
              help="Do not run MT-Track: only score the --compare folders (the first is primary).")
@click.option("--no-plots", is_flag=True, help="Do not draw the PNG plots.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors(PROG)
def eval_main(
    dataset_dir: Path | None,
    suite: str | None,
    cache: Path | None,
    layout: str | None,
    sequences: str | None,
    models: tuple[Path, ...],
    tau: float | None,
    constant_items: tuple[str, ...],
    sweep: bool,
    backend_name: str,
    address: str | None,
    tracker_name: str,
    out: Path,
    workers: int | None,
    threads: int,
    precision: str,
    compare: tuple[str, ...],
    no_track: bool,
    protocol: str,
    no_plots: bool,
    quiet: bool,
) -> None:
    """One-pass evaluation (precision at 20 px, normalised precision, success AUC) of MT-Track
    on DATASET_DIR (OTB, DTB70, UAV123, UAV123@10fps, UAVTrack112_L layouts or ours).

    \b
    Examples:
      mtt-eval ~/data/DTB70 --model model/ --out dtb70_eval
      mtt-eval --suite uav --out eval_out
      mtt-eval ~/data/UAV123_10fps --out ev --compare TCTrack=~/results/UAV123_10fps/TCTrack
      mtt-eval ~/data/UAV123 --backend ray --address head-node:6380 --out uav123_eval
      mtt-eval --suite uav-val --sweep --constant lr=0.05,0.08,0.12 --out sweep_lr
    """
    if (dataset_dir is None) == (suite is None):
        raise InputError("give either DATASET_DIR or --suite NAME (one of them)")
    if no_track and not compare:
        raise InputError("--no-track needs at least one --compare folder to score")
    check_threads(threads, "--threads")
    precisions = precision_axis(precision)
    if len(precisions.values) > 1 and not sweep:
        raise InputError("--precision: several precisions need --sweep")
    precision = precisions.values[0]
    axes = _constant_axes(constant_items, tau, sweep, len(models))
    if sweep and (compare or no_track):
        raise InputError("--sweep scores its own settings: --compare and --no-track are for "
                         "a single run")
    backend = make_backend(backend_name, workers, address)  # Ray imported, not started
    dataset = _open_dataset(dataset_dir, suite, cache, layout, sequences)
    # Everything the user named is read before any tracking time is spent.
    others = _read_compared(compare, dataset, set() if no_track else {tracker_name})
    model_dirs = [] if no_track else [_check_model(m, precisions.values, threads)
                                      for m in models or (None,)]
    # Decided once here, also for a sweep: its workers find the decision in the cache.
    choices = {m: _auto_choice(m, threads) for m in model_dirs if AUTO in precisions.values}
    choice = choices.get(model_dirs[0]) if model_dirs and precision == AUTO else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create folder ({exc.strerror or exc})") from None
    if sweep:
        _sweep(dataset, [model_axis(model_dirs), *axes, precisions], tracker_name, out, backend,
               quiet, threads, precision)
        return

    evaluations: list[TrackerEvaluation] = []
    scored: list[tuple[dict[str, np.ndarray], dict[str, ReportedPresence]]] = []
    extra: dict[str, Any] = {"protocol": protocol}
    if model_dirs:
        factory = MttFactory(str(model_dirs[0]), name=tracker_name,
                             constants=tuple((a.name, float(a.values[0])) for a in axes),
                             threads=threads, precision=precision)
        dataset, ours, tracked = _track_dataset(dataset, factory, out, backend, quiet,
                                                protocol)
        extra.update(tracked)
        if choice is not None:
            extra["precision"] = choice.precision
            extra["precision_choice"] = choice.to_dict()
        evaluations.append(ours)
        # From the files as written, as the OPE scores are.
        scored.append((load_results(out / "results", dataset),
                       load_presence(out / "results", dataset)))
    for name, predictions, fps, presences in others:
        evaluations.append(evaluate(name, dataset, predictions, fps=fps, protocol=protocol))
        scored.append((predictions, presences))
    longterm = []
    if has_absences(dataset):
        for evaluation, (predictions, presences) in zip(evaluations, scored, strict=True):
            figures = evaluate_longterm(evaluation.tracker, dataset, predictions, presences)
            evaluation.extra["longterm"] = figures.to_json()
            longterm.append(figures)

    written = write_outputs(out, dataset, evaluations, extra, plots=not no_plots,
                            longterm=longterm)
    click.echo((out / "table.md").read_text(encoding="utf-8"), nl=False)
    for path in written:
        click.echo(f"{PROG}: wrote {path}", err=True)


def _open_dataset(dataset_dir: Path | None, suite: str | None, cache: Path | None,
                  layout: str | None, sequences: str | None) -> Dataset:
    """The dataset (a folder, or a generated suite rendered into its cache), announced on
    stderr with the sequences its layout had to skip."""
    if suite:
        root = ensure_suite(suite, cache)
    else:
        assert dataset_dir is not None  # the caller checked that one of the two is given
        root = dataset_dir.expanduser()
    names = [n.strip() for n in sequences.split(",") if n.strip()] if sequences else None
    dataset = load_dataset(root, layout, names)
    if suite:  # the cache folder's name carries a digest; plots and tables say the suite's name
        dataset = dataclasses.replace(dataset, name=f"{suite} suite")
    frames = sum(s.frames for s in dataset.sequences)
    click.echo(
        f"{PROG}: {dataset.name} ({dataset.layout} layout): {len(dataset)} sequences, "
        f"{frames} frames",
        err=True,
    )
    for name, reason in dataset.skipped.items():
        click.echo(f"{PROG}: warning: sequence {name} skipped: {reason}", err=True)
    return dataset


def _read_compared(compare: tuple[str, ...], dataset: Dataset, names_seen: set[str]
                   ) -> list[tuple[str, dict[str, np.ndarray], float | None,
                                   dict[str, ReportedPresence]]]:
    """Every --compare folder's results and presence, read and checked against the dataset."""
    others = []
    for text in compare:
        name, folder = parse_compare(text)
        if name in names_seen:
            raise InputError(f"--compare {text}: tracker name {name!r} used twice (use NAME=DIR)")
        names_seen.add(name)
        others.append((name, load_results(folder, dataset), results_fps(folder),
                       load_presence(folder, dataset)))
    return others


def _check_model(model: Path | None, precisions: Sequence[str], threads: int) -> Path:
    model_dir = resolve_model_dir(model)
    if not (model_dir / MANIFEST_NAME).is_file():
        raise InputError(f"--model {model_dir}: no {MANIFEST_NAME} (not an exported model)")
    for precision in precisions:
        for note in preflight(model_dir, precision, threads):
            click.echo(f"{PROG}: note: {note}", err=True)
    return model_dir


def _auto_choice(model_dir: Path, threads: int) -> PrecisionChoice | None:
    """What ``--precision auto`` runs, decided once here (the workers' engines find the same
    decision in the cache), announced on stderr."""
    choice = precision_choice(make_engine(model_dir, AUTO, threads))
    if choice is not None:
        click.echo(f"{PROG}: {choice.summary()}", err=True)
    return choice


def _constant_axes(items: tuple[str, ...], tau: float | None, sweep: bool,
                   models: int) -> list[SweepAxis]:
    """--constant (and --tau, a constant like the others) as axes; one value each unless
    --sweep."""
    axes = constant_axes(items)
    if tau is not None:
        if any(a.name == "tau" for a in axes):
            raise InputError("--tau and --constant tau: give one of them")
        axes.append(constant_axes([f"tau={tau!r}"])[0])
    if not sweep:
        several = next((a for a in axes if len(a.values) > 1), None)
        if several is not None:
            raise InputError(f"--constant {several.name}: several values need --sweep")
        if models > 1:
            raise InputError("several --model folders need --sweep")
    return axes


def _track_dataset(dataset: Dataset, factory: MttFactory, out: Path, backend: Backend,
                   quiet: bool, protocol: str) -> tuple[Dataset, TrackerEvaluation, dict[str, Any]]:
    """Track every sequence into ``out/results`` and score MT-Track from those files; the
    dataset returned lists the sequences that failed on every attempt as skipped."""
    run = run_dataset(dataset, factory, out / "results", backend=backend, progress=not quiet)
    scored = _report_failures(run, dataset)
    for name, sequence_run in run.items():
        if sequence_run.bad_frames:
            click.echo(
                f"{PROG}: warning: sequence {name}: {sequence_run.bad_frames} of "
                f"{len(sequence_run.boxes)} frames could not be decoded; each is scored with "
                "the last box before it",
                err=True,
            )
    # Scored from the files as written, so the summary is what anyone re-scoring the
    # results folder gets (the files round boxes to 1e-4 px).
    predictions = load_results(out / "results", scored)
    _note_other_results(out / "results", scored)  # a failed sequence's older file too
    ours = evaluate(factory.name, scored, predictions, fps=run_fps(run), protocol=protocol)
    extra = {
        "model": factory.model_dir,
        **backend.describe(),
        "workers": run.workers,
        "engine_threads": factory.threads,
        "precision": factory.precision,
        "constants": dict(factory.constants),
        "frames_tracked": sum(r.tracked for r in run.values()),
        "bad_frames": {n: r.bad_frames for n, r in run.items() if r.bad_frames},
        "memory_update_rate": memory_update_rate(run),
    }
    return scored, ours, extra


def _report_failures(run: DatasetRun, dataset: Dataset, label: str = "") -> Dataset:
    """A warning per sequence that failed on every attempt; the dataset without them (an
    MttError if none is left)."""
    where = f" ({label})" if label else ""
    for name, error in run.skipped.items():
        click.echo(f"{PROG}: warning: sequence {name}{where} skipped: failed on every attempt: "
                   f"{error}", err=True)
    scored = run.scored(dataset)
    if not scored.sequences:
        name, error = next(iter(run.skipped.items()))
        raise MttError(f"no sequence could be tracked{where} ({name}: {error})")
    return scored


def _sweep(dataset: Dataset, axes: list[SweepAxis], tracker_name: str, out: Path,
           backend: Backend, quiet: bool, threads: int, precision: str) -> None:
    """Every point of the grid as tasks of one run; sweep.md and sweep.json written together."""
    points = grid_points(axes, out, tracker_name, threads, precision)
    click.echo(f"{PROG}: sweep of {len(points)} settings x {len(dataset)} sequences", err=True)
    results = run_sweep(dataset, points, backend, progress=not quiet)
    for result in results:
        for name, error in result.run.skipped.items():
            click.echo(f"{PROG}: warning: sequence {name} ({result.point.label}) skipped: "
                       f"failed on every attempt: {error}", err=True)
    varying = [a.name for a in axes if len(a.labels) > 1]
    fixed = [f"{a.name}={a.labels[0]}" for a in axes if len(a.labels) == 1]
    notes = [f"{len(dataset)} sequences, {sum(s.frames for s in dataset.sequences)} frames"
             + (f"; fixed: {', '.join(fixed)}" if fixed else "") + "."]
    if any(r.run.skipped for r in results):
        notes.append("Rows with skipped sequences are scored on the others only.")
    markdown = sweep_markdown(results, varying, f"Sweep on {dataset.name}", notes)
    document = sweep_document(results, axes, dataset, {
        **backend.describe(), "workers": results[0].run.workers if results else 0,
        "models": {label: value for label, value in zip(axes[0].labels, axes[0].values,
                                                          strict=True)}})
    written = write_all([(out / "sweep.md", markdown),
                         (out / "sweep.json", json.dumps(document, indent=1) + "\n")], "--out")
    click.echo(markdown, nl=False)
    for path in written:
        click.echo(f"{PROG}: wrote {path}", err=True)


def _note_other_results(folder: Path, dataset: Dataset) -> None:
    """Say when ``folder`` also holds result files of sequences this run did not track (from an
    earlier run into the same --out). They are left alone: they may be results a user wants
    (a run over other --sequences, another dataset), and nothing here scores them."""
    ours = {s.name for s in dataset.sequences}
    others = sorted(p.name for p in folder.glob("*.txt") if p.stem not in ours)
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        click.echo(
            f"{PROG}: note: {folder} also holds {len(others)} result file(s) of sequences not "
            f"in this run ({shown}), left as they were; summary.json scores this run's "
            f"{len(ours)} only",
            err=True,
        )


if __name__ == "__main__":  # python -m mtt_runtime.evaluation.cli
    eval_main(prog_name=PROG)
    sys.exit(0)
