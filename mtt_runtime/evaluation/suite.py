"""The fixed benchmark suites: named lists of generated sequences, made on demand.

The list of specs and seeds below *is* the suite (it is in the repository; the frames are not):
:func:`ensure_suite` renders it with :mod:`mtt_runtime.synthetic.clips` into a cache folder in
the OTB layout (``<seq>/img/0001.jpg``, ``groundtruth_rect.txt``, plus ``attributes.txt``) and
reuses it while nothing changed. The cache folder's name carries a digest of the specs and of the
generator's source, so editing either makes a fresh suite instead of reusing stale frames.

Suites:

``uav``
    The benchmark ``make eval`` runs: 12 sequences of 120 frames at 640x360, one or two UAV
    challenges each (small and ~10 px targets, fast motion with blur, scale and aspect change,
    camera pan and shake, a similar object, partial and full occlusion, leaving and re-entering
    the view, dusk, a low-resolution sensor) and one with several at once.
``uav-val``
    The same 12 conditions, three times each with other seeds (200101-200112, 210101-210112,
    220101-220112: neither training's nor ``uav``'s), for choosing between checkpoints and
    tracking constants without looking at the benchmark.
``uav-test``
    The same 12 conditions three more times (400101-400112, 410101-410112, 420101-420112),
    held out from training, from ``uav`` and from ``uav-val``: a second benchmark, three times
    the size of ``uav``, where one sequence kept or lost moves the AUC by about 0.017 instead
    of 0.05. ``make eval`` runs both benchmarks. Seeds 300101-320112 are not used: a
    benchmark's seeds must never have informed a choice of the tracker's.
``uav-lt``
    Long-term tracking, the target going away and coming back: 16 sequences of 300 to 540
    frames at 640x360 (6510 frames), each with one to three absences of 12 to 290 frames: the
    target leaves the view, is hidden whole under a cover, or the camera cuts to other ground
    and back, the target coming back at another place (:class:`~mtt_runtime.synthetic.clips.
    Absence`). In 10 of them a look-alike stays in view while the target is away, so a
    re-detection can take the wrong object. Seeds 700101-700116: neither training's nor any
    other suite's. The absences are listed in each sequence's ``absences.txt`` and scored by
    :mod:`.longterm` beside OPE.
``uav-lt-val``
    The same 16 conditions on seeds 710101-710116, for choosing a presence rule or
    re-detection and their thresholds without looking at ``uav-lt``.
``tiny``
    Two sequences of 5 frames at 160x120, for tests and smoke runs (one leaves the view, so its
    ground truth has NaN rows).
``real-val``, ``real-val-96``, ``real-val-hold``, ``real-val-shake-turn``, ``real``,
``real-96``, ``real-lt-val``, ``real-lt-val-32``, ``real-lt``
    Real imagery (photographs, real video, photographed cutouts) from the files ``make data``
    fetches, each suite drawing only from its own held-out split of source files:
    :mod:`mtt_runtime.realdata.suites`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from mtt_runtime.errors import InputError
from mtt_runtime.realdata.suites import REAL_SUITES, ensure_real_suite
from mtt_runtime.synthetic import clips as synthetic
from mtt_runtime.synthetic.clips import (
    CUT_AWAY,
    HIDDEN,
    LEAVES_VIEW,
    Absence,
    ClipSpec,
    generate_clip,
    write_otb_sequence,
)

from .datasets import ATTRIBUTES_FILE
from .longterm import write_absences
from .suite_cache import default_cache_dir, render_cached


@dataclass(frozen=True)
class SuiteSequence:
    name: str
    spec: ClipSpec


def _uav(name: str, seed: int, **changes: object) -> SuiteSequence:
    base = ClipSpec(frames=120, width=640, height=360, target_size=(40, 24), seed=seed)
    return SuiteSequence(name, dataclasses.replace(base, **changes))


SUITES: dict[str, tuple[SuiteSequence, ...]] = {
    "uav": (
        _uav("car_cruise", 101),
        _uav("car_small", 102, target_size=(11, 9), camera_jitter=1.0),
        _uav("truck_turn", 103, target_size=(36, 24), scale_change=0.6, aspect_change=0.5),
        _uav("car_fast_blur", 104, motion="fast", motion_blur=5.0),
        _uav("pan_shake", 105, camera_pan=140.0, camera_jitter=2.5),
        _uav("twin_cars", 106, distractor=True),
        _uav("tree_pass", 107, occlusion=True),
        _uav("roof_pass", 108, full_occlusion=True),
        _uav("leaves_view", 109, out_of_view=True),
        _uav("dusk", 110, illumination_change=0.6),
        _uav("low_res", 111, target_size=(24, 16), downscale=3),
        _uav(
            "hard_mix",
            112,
            target_size=(16, 12),
            motion="fast",
            distractor=True,
            camera_jitter=1.5,
            motion_blur=3.0,
            full_occlusion=True,
            scale_change=-0.3,
        ),
    ),
    "tiny": (
        SuiteSequence("tiny_a", ClipSpec(frames=5, width=160, height=120,
                                         target_size=(24, 16), seed=1)),
        SuiteSequence("tiny_b", ClipSpec(frames=5, width=160, height=120, target_size=(20, 14),
                                         out_of_view=True, camera_jitter=0.5, seed=2)),
    ),
}


def _reseeded(offsets: dict[str, int]) -> tuple[SuiteSequence, ...]:
    """The benchmark's 12 conditions once per offset, each on seed + offset."""
    return tuple(
        SuiteSequence(f"{e.name}_{tag}", dataclasses.replace(e.spec, seed=e.spec.seed + offset))
        for tag, offset in offsets.items()
        for e in SUITES["uav"]
    )


# Both on seeds outside TRAIN_SEEDS (mtt_export.train_data), outside uav's and outside each other.
# Validation, for choosing checkpoints and constants:
VALIDATION_SEED_OFFSETS = {"a": 200_000, "b": 210_000, "c": 220_000}
SUITES["uav-val"] = _reseeded(VALIDATION_SEED_OFFSETS)
# A larger held-out benchmark, never used for choosing anything (300_000-320_000 informed a
# choice of the tracker's, so they are no benchmark):
TEST_SEED_OFFSETS = {"t1": 400_000, "t2": 410_000, "t3": 420_000}
SUITES["uav-test"] = _reseeded(TEST_SEED_OFFSETS)


def _away(*plan: tuple[str, int, int]) -> tuple[Absence, ...]:
    return tuple(Absence(kind, start, frames) for kind, start, frames in plan)


# The long-term conditions: name, frames, what differs from uav's 40x24 car on a smooth path,
# and the absences (kind, first frame away, frames away). Each absence lasts 12 to 290 frames,
# ends at least 50 frames before the next begins and 30 before the clip ends, so that every
# return has 30 frames in which to be re-acquired.
LONG_TERM_CONDITIONS: tuple[tuple[str, int, dict[str, object], tuple[Absence, ...]], ...] = (
    ("exit_short", 300, {}, _away((LEAVES_VIEW, 60, 14), (LEAVES_VIEW, 180, 40))),
    ("exit_long", 450, {}, _away((LEAVES_VIEW, 80, 260))),
    ("exit_lookalike", 360, {"distractor": True},
     _away((LEAVES_VIEW, 100, 90), (LEAVES_VIEW, 260, 25))),
    ("cover_short", 300, {}, _away((HIDDEN, 50, 12), (HIDDEN, 170, 35))),
    ("cover_long", 420, {}, _away((HIDDEN, 90, 220))),
    ("cover_lookalike", 360, {"distractor": True}, _away((HIDDEN, 120, 70), (HIDDEN, 260, 20))),
    ("cut_short", 300, {}, _away((CUT_AWAY, 90, 15), (CUT_AWAY, 200, 30))),
    ("cut_long", 480, {}, _away((CUT_AWAY, 100, 290))),
    ("cut_lookalike", 360, {"distractor": True}, _away((CUT_AWAY, 110, 120))),
    ("cuts_lookalike", 420, {"distractor": True},
     _away((CUT_AWAY, 80, 40), (CUT_AWAY, 250, 100))),
    ("mixed", 540, {}, _away((LEAVES_VIEW, 60, 30), (HIDDEN, 190, 50), (CUT_AWAY, 330, 120))),
    ("mixed_lookalike", 540, {"distractor": True},
     _away((CUT_AWAY, 70, 60), (LEAVES_VIEW, 210, 45), (HIDDEN, 360, 80))),
    ("small_lookalike", 420, {"target_size": (16, 12), "distractor": True, "camera_jitter": 1.0},
     _away((LEAVES_VIEW, 90, 50), (CUT_AWAY, 250, 70))),
    ("pan_lookalike", 420, {"camera_pan": 200.0, "camera_jitter": 1.5, "distractor": True},
     _away((HIDDEN, 80, 45), (CUT_AWAY, 230, 110))),
    ("fast_lookalike", 360, {"motion": "fast", "distractor": True},
     _away((LEAVES_VIEW, 100, 35), (CUT_AWAY, 220, 60))),
    ("dusk_lookalike", 480, {"illumination_change": 0.5, "distractor": True},
     _away((CUT_AWAY, 60, 170), (LEAVES_VIEW, 300, 100))),
)


def _long_term(tag: str, offset: int) -> tuple[SuiteSequence, ...]:
    """The long-term conditions once, condition i on seed offset + 101 + i."""
    return tuple(
        _uav(f"{name}_{tag}", offset + 101 + index, frames=frames, absences=absences, **changes)
        for index, (name, frames, changes, absences) in enumerate(LONG_TERM_CONDITIONS)
    )


# Seeds 700101-700116 (the benchmark) and 710101-710116 (its validation): outside training's,
# every other suite's and each other's.
SUITES["uav-lt"] = _long_term("t1", 700_000)
SUITES["uav-lt-val"] = _long_term("a", 710_000)


def suite_names() -> list[str]:
    """The generated suites and the real-imagery ones (``real-val``, ``real``)."""
    return sorted([*SUITES, *REAL_SUITES])


def suite_sequences(name: str) -> tuple[SuiteSequence, ...]:
    if name not in SUITES:
        raise InputError(f"unknown suite {name!r}; choose one of {', '.join(suite_names())}")
    return SUITES[name]


def suite_digest(entries: tuple[SuiteSequence, ...]) -> str:
    """12 hex digits over the specs and the generator's source code."""
    digest = hashlib.sha256()
    specs = [{"name": e.name, **dataclasses.asdict(e.spec)} for e in entries]
    digest.update(json.dumps(specs, sort_keys=True, default=list).encode())
    digest.update(Path(synthetic.__file__).read_bytes())
    return digest.hexdigest()[:12]


def write_sequence(entry: SuiteSequence, folder: Path) -> Path:
    """Render one suite sequence into ``folder`` (OTB layout plus attributes.txt, and
    absences.txt where the spec plans absences)."""
    clip = generate_clip(entry.spec)
    root = write_otb_sequence(clip, folder, overwrite=True)
    (root / ATTRIBUTES_FILE).write_text("".join(f"{a}\n" for a in clip.attributes), "utf-8")
    if clip.absences:
        write_absences(root, clip.absences)
    return root


def ensure_suite(name: str, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The folder of suite ``name``, rendered now unless a complete copy is cached.

    Rendering goes to a temporary folder renamed when complete, so an interrupted run or two
    runs at once never leave a half-written suite that a later run would trust.
    """
    if name in REAL_SUITES:  # real imagery: needs `make data`, says so otherwise
        return ensure_real_suite(name, cache_dir)
    entries = suite_sequences(name)
    base = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = base / f"{name}-{suite_digest(entries)}"

    def write_all(work: Path) -> int:
        for entry in entries:
            write_sequence(entry, work / entry.name)
        return len(entries)

    return render_cached(base, target, write_all)
