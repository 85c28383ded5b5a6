"""Real-imagery samples for training: a random clip or a random still pair from the train split.

``training_clip`` returns the same :class:`~mtt_runtime.synthetic.Clip` that
``synthetic.generate_clip`` does (frames, boxes, visibility through ``drawn_boxes``), so a
sampler of generated clips takes it as it is. Libraries are opened once per data folder and
split and kept, so that decoded photographs are reused from clip to clip. The train-only
packages' files are drawn only when asked for (``wide``), so that the phases trained before
those packages were added draw as they did.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from mtt_runtime.errors import InputError, MttError
from mtt_runtime.synthetic.clips import Clip

from .compose import RealClipSpec, compose
from .library import SourceLibrary, open_library
from .manifest import default_data_dir
from .packages import TRAIN_ONLY_PACKAGES
from .split import TRAIN
from .stills import StillPair, still_pair_from_photo

_LIBRARIES: dict[tuple[Path, str, bool], SourceLibrary] = {}
# Seeds of training clips; the real suites use seeds below this, so that no training clip
# repeats a suite's random draws (their source files differ too: other splits).
REAL_TRAIN_SEEDS = range(1_000_000, 2**31)
ASPECT_CHANGE_SHARE = 0.3  # of random real clips, those whose target turns (its aspect changes)
# Strengths drawn for a recoloured clip (log gain per channel) and a camouflaged one.
RECOLOUR_RANGE = (0.05, 0.35)
CAMOUFLAGE_RANGE = (0.4, 0.9)


def training_library(data_dir: str | os.PathLike[str] | None = None,
                     split: str = TRAIN, wide: bool = False) -> SourceLibrary:
    """The split's library, opened on first use (one-line error without ``make data``);
    without ``wide``, the train-only packages' files are left out."""
    key = (Path(data_dir) if data_dir is not None else default_data_dir(), split, wide)
    if key not in _LIBRARIES:
        _LIBRARIES[key] = open_library(key[0], split,
                                       left_out=() if wide else TRAIN_ONLY_PACKAGES)
    return _LIBRARIES[key]


def random_real_spec(rng: np.random.Generator, frames: int, width: int, height: int,
                     seed: int, max_side_share: float = 0.28,
                     min_side_share: float = 0.0,
                     aspect_change_share: float = ASPECT_CHANGE_SHARE,
                     recolour_share: float = 0.0,
                     camouflage_share: float = 0.0) -> RealClipSpec:
    """A random mix of the conditions the real suites test (sizes as a UAV sees them, from
    ``min_side_share`` (at least 8 px) up to ``max_side_share`` of the frame's short side;
    ``aspect_change_share`` of the targets change their aspect, as an object that turns;
    ``recolour_share`` of the clips recolour target and ground, ``camouflage_share`` move the
    target's colour toward its ground's)."""
    for what, share in (("aspect change", aspect_change_share), ("recolour", recolour_share),
                        ("camouflage", camouflage_share)):
        if not 0.0 <= share <= 1.0:
            raise InputError(f"{what} share {share}: must lie in 0..1")
    if not 0.0 <= min_side_share <= max_side_share:
        raise InputError(f"target side shares {min_side_share}..{max_side_share}: need "
                         "0 <= min <= max")
    short = min(width, height)
    side = float(np.exp(rng.uniform(np.log(max(8.0, min_side_share * short)),
                                    np.log(max_side_share * short))))
    spec = RealClipSpec(
        frames=frames, width=width, height=height, target_side=side,
        target=str(rng.choice(["cutout", "cutout", "crop"])),
        background="video" if rng.random() < 0.2 else "image",
        motion=str(rng.choice(["static", "smooth", "smooth", "fast"])),
        scale_change=float(rng.uniform(-0.3, 0.4)),
        aspect_change=(float(rng.uniform(-0.4, 0.5)) if rng.random() < aspect_change_share
                       else 0.0),
        camera_pan=float(rng.uniform(0, 150)),
        camera_jitter=float(rng.uniform(0, 2.5)),
        camera_zoom=float(rng.uniform(-0.3, 0.5)) if rng.random() < 0.4 else 0.0,
        motion_blur=float(rng.uniform(1, 6)) if rng.random() < 0.3 else 0.0,
        illumination_change=float(rng.uniform(0, 0.5)) if rng.random() < 0.3 else 0.0,
        darkness=float(rng.uniform(0.3, 0.75)) if rng.random() < 0.15 else 0.0,
        occlusion=bool(rng.random() < 0.2),
        distractor=bool(rng.random() < 0.5),
        seed=seed,
    )
    # Drawn after the rest and only when asked for, so that shares of 0 replay earlier phases.
    tones: dict[str, float] = {}
    if recolour_share and rng.random() < recolour_share:
        tones["recolour"] = float(rng.uniform(*RECOLOUR_RANGE))
    if camouflage_share and rng.random() < camouflage_share:
        tones["camouflage"] = float(rng.uniform(*CAMOUFLAGE_RANGE))
    return dataclasses.replace(spec, **tones) if tones else spec


def training_clip(rng: np.random.Generator, data_dir: str | os.PathLike[str] | None = None,
                  split: str = TRAIN, frames: int = 80, width: int = 640,
                  height: int = 360, max_side_share: float = 0.28,
                  min_side_share: float = 0.0,
                  aspect_change_share: float = ASPECT_CHANGE_SHARE,
                  recolour_share: float = 0.0, camouflage_share: float = 0.0,
                  wide: bool = False) -> Clip:
    """A random real-imagery clip from ``split`` (default train) of the data folder
    (``wide``: the train-only packages too)."""
    library = training_library(data_dir, split, wide)
    for _ in range(100):
        seed = int(rng.integers(REAL_TRAIN_SEEDS.start, REAL_TRAIN_SEEDS.stop))
        spec = random_real_spec(rng, frames, width, height, seed, max_side_share,
                                min_side_share, aspect_change_share, recolour_share,
                                camouflage_share)
        try:
            return compose(spec, library).clip
        except MttError:  # a spec that cannot be composed here: draw another
            continue
    raise RuntimeError(f"100 random real specs in a row could not be composed from {split}")


def training_still_pair(rng: np.random.Generator,
                        data_dir: str | os.PathLike[str] | None = None, split: str = TRAIN,
                        size: tuple[int, int] = (640, 360),
                        wide: bool = False) -> StillPair:
    """A random still pair from a photograph of ``split`` (default train; ``wide``: the
    train-only packages too)."""
    library = training_library(data_dir, split, wide)
    if not library.images:
        raise InputError(f"no image in the {split} split of {library.data_dir}")
    entry = library.images[int(rng.integers(len(library.images)))]
    return still_pair_from_photo(library.photo(entry), rng, size, source=entry.file)
