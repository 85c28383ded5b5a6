"""The real-imagery suites: ``real-val`` and ``real-val-96`` (for choosing), ``real`` (the
benchmark) and ``real-96``.

``real`` and ``real-val`` are 16 conditions twice over (32 sequences, 80 to 150 frames),
``real-val-96`` and ``real-96`` the same conditions six times over (``real-val``'s and
``real``'s 32 among them), composed from their own split of the fetched files: the validation
suites from the val split, ``real`` and ``real-96`` from the test split, neither from anything
training sees. ``real-96`` tells apart trackers that ``real``'s 32 sequences cannot; like
``real``, it is never used for a choice. Conditions: small and tiny targets
from a panning UAV camera, crop targets, zoom in and out, scale and aspect change, fast motion
with blur, pan and shake, look-alike stamps and look-alike crops, a cutout passing in front,
night, real video as the ground, large targets filling a third of a 176x144 frame, and several
at once.

Rendered on demand into ``$MTT_HOME/suites/<name>-<digest>`` in the OTB layout (plus
``attributes.txt`` and ``sources.txt``, the data files each sequence shows). The digest covers
the specs, the SHA-256 of every file of the split and the composing code, so a change to any of
them makes a fresh suite. Without the data: a one-line error that says to run ``make data``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.datasets import ATTRIBUTES_FILE
from mtt_runtime.evaluation.suite_cache import default_cache_dir, render_cached
from mtt_runtime.synthetic import clips as synthetic
from mtt_runtime.synthetic.clips import write_otb_sequence

from . import compose as compose_module
from . import library as library_module
from . import split as split_module
from .compose import RealClipSpec, compose
from .library import SourceLibrary, open_library
from .split import TEST, VAL

SOURCES_FILE = "sources.txt"


@dataclass(frozen=True)
class RealSuiteSequence:
    name: str
    spec: RealClipSpec


def _base(seed: int, frames: int, **changes: object) -> RealClipSpec:
    base = RealClipSpec(frames=frames, width=640, height=360, target_side=28.0,
                        camera_pan=60.0, camera_jitter=0.5, seed=seed)
    return dataclasses.replace(base, **changes)


# name, frames, what differs from a 640x360 view of a 28 px target with a slow pan.
CONDITIONS: tuple[tuple[str, int, dict[str, object]], ...] = (
    ("stamp_small_pan", 120, {"target_side": 9.0, "camera_pan": 180.0, "camera_jitter": 1.0}),
    ("crop_cruise", 120, {"target": "crop", "target_side": 36.0}),
    ("zoom_in", 120, {"target_side": 16.0, "camera_zoom": 0.8}),
    ("zoom_out", 100, {"target_side": 48.0, "camera_zoom": -0.45}),
    ("turn_grow", 120, {"target_side": 24.0, "scale_change": 0.5, "aspect_change": 0.5}),
    ("fast_blur", 100, {"motion": "fast", "motion_blur": 5.0}),
    ("pan_shake", 120, {"camera_pan": 200.0, "camera_jitter": 2.5}),
    ("lookalike_stamp", 120, {"distractor": True}),
    ("lookalike_crop", 120, {"target": "crop", "target_side": 30.0, "distractor": True}),
    ("passes_behind", 120, {"target_side": 34.0, "occlusion": True}),
    ("night", 100, {"darkness": 0.7}),
    ("video_ground", 120, {"background": "video", "target_side": 24.0}),
    ("video_lookalike_crop", 100, {"background": "video", "target": "crop",
                                   "target_side": 30.0, "distractor": True}),
    # sqrt(176 * 144 / 3) = 92: boxes of about a third of the frame.
    ("large_close", 80, {"width": 176, "height": 144, "target_side": 90.0,
                         "camera_pan": 30.0}),
    ("large_moving", 100, {"width": 176, "height": 144, "target_side": 64.0,
                           "scale_change": 0.2, "camera_jitter": 1.0}),
    ("hard_mix", 150, {"target_side": 14.0, "motion": "fast", "distractor": True,
                       "camera_jitter": 1.5, "motion_blur": 3.0, "darkness": 0.4,
                       "occlusion": True}),
)


def _suite(offsets: dict[str, int]) -> tuple[RealSuiteSequence, ...]:
    """The conditions once per offset; seeds (offset + 101 + index) stay below training's."""
    return tuple(
        RealSuiteSequence(f"{name}_{tag}", _base(offset + 101 + index, frames, **changes))
        for tag, offset in offsets.items()
        for index, (name, frames, changes) in enumerate(CONDITIONS)
    )


# suite name -> (the split it draws from, its sequences)
REAL_SUITES: dict[str, tuple[str, tuple[RealSuiteSequence, ...]]] = {
    "real-val": (VAL, _suite({"a": 500_000, "b": 510_000})),
    # real-val's 32 plus four more draws of each condition: 96 sequences, for choices that
    # 32 sequences cannot resolve (their bootstrap intervals span about +-0.05 AUC).
    "real-val-96": (VAL, _suite({"a": 500_000, "b": 510_000, "c": 520_000, "d": 530_000,
                                 "e": 540_000, "f": 550_000})),
    "real": (TEST, _suite({"t1": 600_000, "t2": 610_000})),
    # real's 32 plus four more draws of each condition, from the test split.
    "real-96": (TEST, _suite({"t1": 600_000, "t2": 610_000, "t3": 620_000, "t4": 630_000,
                              "t5": 640_000, "t6": 650_000})),
}


def real_suite_digest(name: str, library: SourceLibrary) -> str:
    """12 hex digits over the specs, the split's files and the code that composes them."""
    split, entries = REAL_SUITES[name]
    digest = hashlib.sha256()
    specs = [{"name": e.name, **dataclasses.asdict(e.spec)} for e in entries]
    digest.update(json.dumps({"split": split, "specs": specs}, sort_keys=True).encode())
    files = sorted((f.file, f.sha256) for f in library.files())
    digest.update(json.dumps(files).encode())
    for module in (synthetic, compose_module, library_module, split_module):
        digest.update(Path(module.__file__ or "").read_bytes())
    return digest.hexdigest()[:12]


def write_real_sequence(entry: RealSuiteSequence, library: SourceLibrary, folder: Path) -> Path:
    """Compose one sequence into ``folder``: OTB layout, attributes.txt and sources.txt."""
    composition = compose(entry.spec, library)
    root = write_otb_sequence(composition.clip, folder, overwrite=True)
    tags = composition.clip.attributes
    (root / ATTRIBUTES_FILE).write_text("".join(f"{a}\n" for a in tags), "utf-8")
    (root / SOURCES_FILE).write_text(
        "".join(f"{role}: {file}\n" for role, file in composition.sources.items()), "utf-8")
    return root


def ensure_real_suite(name: str, cache_dir: str | os.PathLike[str] | None = None,
                      data_dir: str | os.PathLike[str] | None = None) -> Path:
    """The folder of real suite ``name``, composed now unless a complete copy is cached.

    The split's files are checked against the manifest's SHA-256 first; a missing manifest or
    file is a one-line error that says to run ``make data``.
    """
    if name not in REAL_SUITES:
        raise InputError(f"unknown real suite {name!r}; choose one of {', '.join(REAL_SUITES)}")
    split, entries = REAL_SUITES[name]
    library = open_library(data_dir, split, verify=True)
    if not library.images or not library.cutouts:
        raise InputError(f"the {split} split of {library.data_dir} has no image or no cutout; "
                         "run 'make data' with the full package list")
    base = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = base / f"{name}-{real_suite_digest(name, library)}"

    def write_all(work: Path) -> int:
        for entry in entries:
            write_real_sequence(entry, library, work / entry.name)
        return len(entries)

    return render_cached(base, target, write_all)
