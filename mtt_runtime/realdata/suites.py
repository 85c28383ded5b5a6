"""The real-imagery suites: ``real-val``, ``real-val-96``, ``real-val-hold`` and
``real-val-shake-turn`` (for choosing), ``real`` (the benchmark) and ``real-96``; for
long-term tracking ``real-lt-val`` and ``real-lt-val-32`` (for choosing) and ``real-lt``.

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
``real-val-hold`` is the eight conditions where a held target is hardest to keep
(``HOLD_CONDITIONS``) twelve times over from the val split, for the presence rule's cost on
targets that never leave; ``real-val-shake-turn`` is pan-and-shake and turn-and-grow 48 times
over (``SHAKE_TURN_CONDITIONS``), where that cost is rare per draw.

``real-lt`` (from the test split) and ``real-lt-val`` (from the val split) are 16 long-term
conditions once each (300 to 540 frames, 6390 frames in all, seeds 800101-800116 and
810101-810116), ``real-lt-val-32`` the same conditions twice from the val split
(``real-lt-val``'s 16 and seeds 820101-820116): the target goes away and comes back one to
three times, for 12 to 290 frames, by leaving the view, by an opaque cover cut from another
photograph passing over it, or by a camera cut to another photograph and back, the target
coming back at another place; in 10 of them a look-alike (a stamp of the same kind, or another
crop of the target's photograph) stays in view while it is away. Each sequence's
``absences.txt`` names its absences.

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
from mtt_runtime.evaluation.longterm import write_absences
from mtt_runtime.evaluation.suite_cache import default_cache_dir, render_cached
from mtt_runtime.synthetic import clips as synthetic
from mtt_runtime.synthetic.clips import CUT_AWAY, HIDDEN, LEAVES_VIEW, Absence, write_otb_sequence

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


def _suite(offsets: dict[str, int], only: tuple[str, ...] = ()
           ) -> tuple[RealSuiteSequence, ...]:
    """The conditions (those named in ``only``, else all) once per offset; seeds (offset + 101
    + index) stay below training's."""
    return tuple(
        RealSuiteSequence(f"{name}_{tag}", _base(offset + 101 + index, frames, **changes))
        for tag, offset in offsets.items()
        for index, (name, frames, changes) in enumerate(CONDITIONS)
        if not only or name in only
    )


# The conditions where a held target is hardest to keep: a look-alike beside it, a cover
# passing over it, its look changing, the camera shaking or blurring it.
HOLD_CONDITIONS = ("turn_grow", "fast_blur", "pan_shake", "lookalike_stamp", "lookalike_crop",
                   "passes_behind", "video_lookalike_crop", "hard_mix")


# Where the presence rule loses held targets of real: a camera shake blurs the target under
# the filter, a turn changes its look faster than the filter learns it.
SHAKE_TURN_CONDITIONS = ("pan_shake", "turn_grow")


def _away(*plan: tuple[str, int, int]) -> tuple[Absence, ...]:
    return tuple(Absence(kind, start, frames) for kind, start, frames in plan)


# The long-term conditions: name, frames, what differs from the base view, and the absences
# (kind, first frame away, frames away): 12 to 290 frames each, at least 50 frames apart and
# 30 before the clip's end, so that every return has 30 frames in which to be re-acquired.
LONG_TERM_CONDITIONS: tuple[tuple[str, int, dict[str, object], tuple[Absence, ...]], ...] = (
    ("stamp_exit", 300, {}, _away((LEAVES_VIEW, 60, 14), (LEAVES_VIEW, 180, 40))),
    ("crop_exit_long", 450, {"target": "crop", "target_side": 36.0},
     _away((LEAVES_VIEW, 80, 260))),
    ("lookalike_stamp_exit", 360, {"distractor": True},
     _away((LEAVES_VIEW, 100, 90), (LEAVES_VIEW, 260, 25))),
    ("stamp_cover", 300, {}, _away((HIDDEN, 50, 12), (HIDDEN, 170, 35))),
    ("crop_cover_long", 420, {"target": "crop", "target_side": 36.0}, _away((HIDDEN, 90, 220))),
    ("lookalike_crop_cover", 360, {"target": "crop", "target_side": 30.0, "distractor": True},
     _away((HIDDEN, 120, 70), (HIDDEN, 260, 20))),
    ("stamp_cut", 300, {}, _away((CUT_AWAY, 90, 15), (CUT_AWAY, 200, 30))),
    ("stamp_cut_long", 480, {}, _away((CUT_AWAY, 100, 290))),
    ("lookalike_stamp_cut", 360, {"distractor": True}, _away((CUT_AWAY, 110, 120))),
    ("lookalike_crop_cuts", 420, {"target": "crop", "target_side": 30.0, "distractor": True},
     _away((CUT_AWAY, 80, 40), (CUT_AWAY, 250, 100))),
    ("video_mixed", 420, {"background": "video", "target_side": 24.0},
     _away((LEAVES_VIEW, 60, 30), (HIDDEN, 170, 50), (CUT_AWAY, 290, 80))),
    ("lookalike_mixed", 540, {"distractor": True},
     _away((CUT_AWAY, 70, 60), (LEAVES_VIEW, 210, 45), (HIDDEN, 360, 80))),
    ("small_lookalike", 420, {"target_side": 14.0, "distractor": True, "camera_pan": 180.0,
                              "camera_jitter": 1.0},
     _away((LEAVES_VIEW, 90, 50), (CUT_AWAY, 250, 70))),
    ("pan_lookalike", 420, {"camera_pan": 200.0, "camera_jitter": 1.5, "distractor": True},
     _away((HIDDEN, 80, 45), (CUT_AWAY, 230, 110))),
    ("fast_lookalike", 360, {"motion": "fast", "motion_blur": 3.0, "distractor": True},
     _away((LEAVES_VIEW, 100, 35), (CUT_AWAY, 220, 60))),
    ("night_lookalike", 480, {"darkness": 0.6, "distractor": True},
     _away((CUT_AWAY, 60, 170), (LEAVES_VIEW, 300, 100))),
)


def _long_term(tag: str, offset: int) -> tuple[RealSuiteSequence, ...]:
    """The long-term conditions once, condition i on seed offset + 101 + i."""
    return tuple(
        RealSuiteSequence(f"{name}_{tag}", _base(offset + 101 + index, frames,
                                                 absences=absences, **changes))
        for index, (name, frames, changes, absences) in enumerate(LONG_TERM_CONDITIONS)
    )


# suite name -> (the split it draws from, its sequences)
REAL_SUITES: dict[str, tuple[str, tuple[RealSuiteSequence, ...]]] = {
    "real-val": (VAL, _suite({"a": 500_000, "b": 510_000})),
    # real-val's 32 plus four more draws of each condition: 96 sequences, for choices that
    # 32 sequences cannot resolve (their bootstrap intervals span about +-0.05 AUC).
    "real-val-96": (VAL, _suite({"a": 500_000, "b": 510_000, "c": 520_000, "d": 530_000,
                                 "e": 540_000, "f": 550_000})),
    # Those conditions twelve times over, none of real-val-96's draws: for whether the presence
    # rule keeps a held target, which real-val-96 sees on a few sequences only.
    "real-val-hold": (VAL, _suite(dict(zip("ghijklmnopqr", range(660_000, 780_000, 10_000),
                                           strict=True)), HOLD_CONDITIONS)),
    # Pan-and-shake and turn-and-grow 48 times over: the two conditions where real's held
    # targets are lost, each failure rare enough per draw that a dozen draws may miss it.
    "real-val-shake-turn": (VAL, _suite({f"s{k}": 830_000 + 1000 * k for k in range(48)},
                                        SHAKE_TURN_CONDITIONS)),
    "real": (TEST, _suite({"t1": 600_000, "t2": 610_000})),
    # real's 32 plus four more draws of each condition, from the test split.
    "real-96": (TEST, _suite({"t1": 600_000, "t2": 610_000, "t3": 620_000, "t4": 630_000,
                              "t5": 640_000, "t6": 650_000})),
    # Long-term: the benchmark from the test split, its validation from the val split.
    "real-lt": (TEST, _long_term("t1", 800_000)),
    "real-lt-val": (VAL, _long_term("a", 810_000)),
    # real-lt-val's 16 plus another draw of each condition: for choices that one draw of each
    # cannot resolve.
    "real-lt-val-32": (VAL, _long_term("a", 810_000) + _long_term("b", 820_000)),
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
    """Compose one sequence into ``folder``: OTB layout, attributes.txt and sources.txt (and
    absences.txt where the spec plans absences)."""
    composition = compose(entry.spec, library)
    root = write_otb_sequence(composition.clip, folder, overwrite=True)
    if composition.clip.absences:
        write_absences(root, composition.clip.absences)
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
