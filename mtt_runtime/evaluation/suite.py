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
``tiny``
    Two sequences of 5 frames at 160x120, for tests and smoke runs (one leaves the view, so its
    ground truth has NaN rows).
``real-val``, ``real``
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
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_otb_sequence

from .datasets import ATTRIBUTES_FILE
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
    """Render one suite sequence into ``folder`` (OTB layout plus attributes.txt)."""
    clip = generate_clip(entry.spec)
    root = write_otb_sequence(clip, folder, overwrite=True)
    (root / ATTRIBUTES_FILE).write_text("".join(f"{a}\n" for a in clip.attributes), "utf-8")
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
