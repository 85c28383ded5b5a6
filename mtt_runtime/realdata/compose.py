"""Sequences of real imagery with exact ground truth: a real target moving over a real view.

The target is a cutout (a photographed object with its alpha outline) or a crop of a
photograph; the background is a photograph or the frames of a real video, seen by a virtual
camera that pans, shakes and zooms. Optionally a look-alike (another stamp of the target's
folder, or another crop of the same photograph) moves elsewhere, another cutout crosses in
front of the target, and the frames are blurred along the motion, darkened and noisy.

The geometry is :mod:`mtt_runtime.synthetic.clips`'s: the same ClipSpec fields, random streams,
target path, camera offsets, sub-pixel paste, blur kernel and attribute tags, so a real clip and a
generated one with the same spec move alike. Ground truth is the pasted texture's rectangle
(the cutout is cropped to its outline first), exact by construction: pixels fully inside the
box are target, pixels fully outside are what lies under it. The target leaves the view or is
hidden only in a spec's planned ``absences`` (ClipSpec's :class:`Absence`, with the same
geometry: ``plan_absences``): it moves out across a frame edge, an opaque cover cut from
another photograph slides over it, or the view cuts to another photograph and back, shifted,
the target coming back at another place; ground truth is NaN on those frames only.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass

import cv2
import numpy as np

from mtt_runtime.errors import InputError
from mtt_runtime.synthetic.clips import (
    CAMERA_MOTION,
    MOTIONS,
    Absence,
    AbsencePlan,
    Clip,
    ClipSpec,
    Layer,
    _attributes,
    _blur_kernel,
    _boxes,
    _camera_offsets,
    _motion_directions,
    _object_path,
    _overlap,
    _ramp,
    _visible_part,
    absence_runs,
    crossing_boxes,
    paste_layers,
    plan_absences,
)

from .library import SourceLibrary
from .manifest import DataFile

# Not a UAV123 attribute: a scene that is dark throughout (night), unlike the ramp of
# "Illumination Variation"; UAVDT and VisDrone tag it.
LOW_ILLUMINATION = "Low Illumination"

TARGET_KINDS: tuple[str, ...] = ("cutout", "crop")
BACKGROUND_KINDS: tuple[str, ...] = ("image", "video")

# Cutouts much wider than tall (or taller than wide) make few-pixel-thick boxes at UAV sizes.
MAX_CUTOUT_ASPECT = 3.0
# The share of the photograph's short side a crop target is cut from.
CROP_SHARE = (0.08, 0.3)
# The share of the background photograph's width the first view covers (before the pan):
# from a close look at a quarter of it to the whole picture.
VIEW_SHARE = (0.25, 1.0)
# Candidate places for a crop target; the most textured wins (a flat patch of sky is no object).
CROP_CANDIDATES = 8

# "tone" and the absences' streams are last: streams are spawned by index, so the others draw as
# they did before them.
_STREAMS = ("background", "target", "path", "camera", "distractor", "occluder", "sensor",
            "tone", "absence", "elsewhere")
# The share of a photograph's short side a cover is cut from (at most: it is also kept inside
# the photograph).
COVER_SHARE = (0.15, 0.4)


@dataclass(frozen=True)
class RealClipSpec:
    """What to compose; sizes in frame pixels.

    target_side: square root of the target's area at frame 0 (its aspect is the cutout's, or
        a random one for a crop); shrunk when the target would not fit the frame.
    target: 'cutout' or 'crop'. background: 'image' or 'video' (a split without videos uses
        an image).
    camera_zoom: relative change of the camera's magnification over the clip (0.5: the last
        frame shows everything 1.5 times larger), background and target alike; it is part of
        the target's scale change, with ``scale_change`` the target's own (it comes closer).
    darkness: the scene is this much darker throughout (0.7: 30 % of the light) with the
        sensor noise of a dark scene; ``illumination_change`` is a ramp, as in ClipSpec.
    absences: as ClipSpec's; a camera cut shows another photograph of the split, a cover is an
        opaque crop of one.
    The other fields are ClipSpec's.
    """

    frames: int = 100
    width: int = 640
    height: int = 360
    target_side: float = 32.0
    target: str = "cutout"
    background: str = "image"
    motion: str = "smooth"
    scale_change: float = 0.0
    aspect_change: float = 0.0
    camera_pan: float = 0.0
    camera_jitter: float = 0.0
    camera_zoom: float = 0.0
    motion_blur: float = 0.0
    illumination_change: float = 0.0
    darkness: float = 0.0
    occlusion: bool = False
    distractor: bool = False
    recolour: float = 0.0
    camouflage: float = 0.0
    seed: int = 0
    absences: tuple[Absence, ...] = ()

    def __post_init__(self) -> None:
        def bad(message: str) -> InputError:
            return InputError(f"invalid real clip spec: {message}")

        if self.target not in TARGET_KINDS:
            raise bad(f"target must be one of {', '.join(TARGET_KINDS)}, got {self.target!r}")
        if self.background not in BACKGROUND_KINDS:
            raise bad(f"background must be one of {', '.join(BACKGROUND_KINDS)}, "
                      f"got {self.background!r}")
        if self.motion not in MOTIONS:
            raise bad(f"motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")
        if not (math.isfinite(self.target_side) and self.target_side >= 3):
            raise bad(f"target_side must be at least 3 px, got {self.target_side}")
        if not (math.isfinite(self.camera_zoom) and self.camera_zoom > -0.9):
            raise bad(f"camera_zoom must be > -0.9, got {self.camera_zoom}")
        if not (math.isfinite(self.darkness) and 0 <= self.darkness < 1):
            raise bad(f"darkness must be in [0, 1), got {self.darkness}")
        if not (math.isfinite(self.scale_change) and self.scale_change > -0.9):
            raise bad(f"scale_change must be > -0.9, got {self.scale_change}")
        if not 0 <= self.recolour <= 1:  # also false for nan
            raise bad(f"recolour must be in [0, 1], got {self.recolour}")
        if not 0 <= self.camouflage <= 1:
            raise bad(f"camouflage must be in [0, 1], got {self.camouflage}")


@dataclass(eq=False)
class Composition:
    """A composed clip and the data files it shows, by role (background, target,
    distractor, occluder)."""

    clip: Clip
    sources: dict[str, str]


def _streams(seed: int) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(int(seed)).spawn(len(_STREAMS))
    return {n: np.random.default_rng(c) for n, c in zip(_STREAMS, children, strict=True)}


def _sizes(spec: ClipSpec) -> np.ndarray:
    """(F, 2) target sizes: the scale ramp and the constant-area aspect ramp of ClipSpec."""
    ramp = _ramp(spec.frames)
    sizes = (1.0 + spec.scale_change * ramp)[:, None] * np.asarray(spec.target_size, np.float64)
    if spec.aspect_change:
        stretch = np.sqrt(1.0 + spec.aspect_change * ramp)
        sizes[:, 0] *= stretch
        sizes[:, 1] /= stretch
    return sizes


def _fitted_size(spec: RealClipSpec, aspect: float, total_scale: float) -> tuple[float, float]:
    """(w, h) at frame 0 for ``target_side`` and ``aspect``, shrunk until the largest size the
    clip reaches fits the frame with ClipSpec's room for camera shake."""
    w, h = spec.target_side * math.sqrt(aspect), spec.target_side / math.sqrt(aspect)
    grow = max(1.0, 1.0 + total_scale)
    stretch = math.sqrt(1.0 + spec.aspect_change)
    grow_w, grow_h = grow * max(1.0, stretch), grow * max(1.0, 1.0 / stretch)
    room = 2 * (3 * spec.camera_jitter + 1) + 1
    shrink = min(1.0, (spec.width - room) / (w * grow_w), (spec.height - room) / (h * grow_h))
    return max(w * shrink, 2.0), max(h * shrink, 2.0)


def _resized(texture: np.ndarray, width: int, height: int) -> np.ndarray:
    """A premultiplied texture at (width, height): area averaging down, bilinear up."""
    if texture.shape[1] == width and texture.shape[0] == height:
        return texture
    shrinking = width < texture.shape[1] and height < texture.shape[0]
    flags = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(texture, (width, height), interpolation=flags)


def _pick_cutout(rng: np.random.Generator, library: SourceLibrary,
                 avoid: Collection[str] = ()) -> DataFile:
    """A random cutout, not one of ``avoid``, whose aspect stays within MAX_CUTOUT_ASPECT (a few
    tries; the last one is kept)."""
    pool = [c for c in library.cutouts if c.category not in avoid] or library.cutouts
    if not pool:
        raise InputError(f"no cutout in the {library.split} split of {library.data_dir}")
    for _ in range(8):
        entry = pool[int(rng.integers(len(pool)))]
        texture = library.cutout(entry)
        aspect = texture.shape[1] / texture.shape[0]
        if 1 / MAX_CUTOUT_ASPECT <= aspect <= MAX_CUTOUT_ASPECT:
            break
    return entry


def textured_box(rng: np.random.Generator, photo: np.ndarray, aspect: float,
                 avoid: np.ndarray | None = None,
                 share: tuple[float, float] = CROP_SHARE) -> np.ndarray:
    """A box (x, y, w, h) in photo pixels, a random ``share`` of its short side, at the most
    textured of a few random places; ``avoid`` (another such box) is not overlapped."""
    ph, pw = photo.shape[:2]
    side = rng.uniform(*share) * min(pw, ph)
    w = min(side * math.sqrt(aspect), 0.9 * pw)
    h = min(side / math.sqrt(aspect), 0.9 * ph)
    grey = cv2.cvtColor(np.ascontiguousarray(photo), cv2.COLOR_BGR2GRAY)
    best, best_score = None, -1.0
    for _ in range(CROP_CANDIDATES):
        box = np.array([rng.uniform(0, pw - w), rng.uniform(0, ph - h), w, h])
        if avoid is not None and _overlap(box, avoid, inflate=1.0):
            continue
        x0, y0 = int(box[0]), int(box[1])
        score = float(grey[y0:y0 + max(int(h), 1), x0:x0 + max(int(w), 1)].std())
        if score > best_score:
            best, best_score = box, score
    if best is None:  # every try overlapped: the far corner from ``avoid``
        assert avoid is not None
        best = np.array([0.0 if avoid[0] > pw / 2 else pw - w,
                         0.0 if avoid[1] > ph / 2 else ph - h, w, h])
    return best


def _cut(photo: np.ndarray, box: np.ndarray, width: int, height: int) -> np.ndarray:
    """The photo's sub-pixel box resampled to (width, height), as premultiplied BGRA (alpha 1)."""
    x, y, w, h = (float(v) for v in box)
    sx, sy = w / width, h / height
    # Destination pixel centre -> source pixel centre (pixel i spans [i, i+1)).
    matrix = np.array([[sx, 0.0, x + 0.5 * sx - 0.5], [0.0, sy, y + 0.5 * sy - 0.5]])
    source = photo
    if sx > 2 or sy > 2:  # reduce first, so that bilinear sampling does not alias
        factor = max(sx, sy) / 1.5
        source = cv2.resize(photo, None, fx=1 / factor, fy=1 / factor,
                            interpolation=cv2.INTER_AREA)
        fx, fy = source.shape[1] / photo.shape[1], source.shape[0] / photo.shape[0]
        matrix = np.array([[sx * fx, 0.0, (x + 0.5 * sx) * fx - 0.5],
                           [0.0, sy * fy, (y + 0.5 * sy) * fy - 0.5]])
    patch = cv2.warpAffine(source, matrix, (width, height),
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REFLECT)
    texture = np.ones((height, width, 4), np.float32)
    texture[..., :3] = patch
    return texture


def _view_scales(spec: RealClipSpec, frame_size: tuple[int, int], source_size: tuple[int, int],
                 drift: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the camera's magnification (frame px per source px) and the source point at
    the frame's centre, so that every view lies inside the source."""
    width, height = frame_size
    sw, sh = source_size
    span = drift.max(axis=0) - drift.min(axis=0)
    zoom = 1.0 + spec.camera_zoom * _ramp(spec.frames)
    zoom = zoom / zoom.min()  # the widest view has magnification 1 x the base
    # The widest view plus the drift (frame px at the base magnification) must fit the source.
    need = max((width + span[0] + 2) / sw, (height + span[1] + 2) / sh)
    chosen = width / (rng.uniform(*VIEW_SHARE) * sw)
    base = max(need, chosen)
    scales = base * zoom
    # Source coordinates of the frame centre: a random start, then the drift in source px.
    offsets = drift / scales[:, None]
    low = np.array([width, height]) / (2 * scales[:, None]) - offsets
    high = np.array([sw, sh]) - np.array([width, height]) / (2 * scales[:, None]) - offsets
    lo, hi = low.max(axis=0), high.min(axis=0)
    start = np.where(hi > lo, lo + rng.uniform(size=2) * (hi - lo), (lo + hi) / 2)
    return scales, start + offsets


def _render_view(source: np.ndarray, scale: float, centre: np.ndarray,
                 frame_size: tuple[int, int]) -> np.ndarray:
    """The frame that shows ``source`` at ``scale`` with ``centre`` (source px) in the middle."""
    width, height = frame_size
    inv = 1.0 / scale
    # Destination pixel index u -> source index: centre + (u + 0.5 - W/2) / scale - 0.5.
    matrix = np.array([
        [inv, 0.0, centre[0] + (0.5 - width / 2) * inv - 0.5],
        [0.0, inv, centre[1] + (0.5 - height / 2) * inv - 0.5],
    ])
    return cv2.warpAffine(source, matrix, (width, height),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)


def _reduced(source: np.ndarray, scales: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The source reduced once so that no frame samples it below 1:1 (bilinear sampling of a
    larger source would alias), and the magnifications that apply to the reduced copy."""
    low = float(scales.min())
    if low >= 1.0:
        return source, scales
    size = (max(1, round(source.shape[1] * low)), max(1, round(source.shape[0] * low)))
    reduced = cv2.resize(source, size, interpolation=cv2.INTER_AREA)
    return reduced, scales * (source.shape[1] / size[0])


@dataclass
class _TargetLook:
    """The target's source file, its picture at the clip's largest size, and where it came
    from (the photograph and box of a crop target; None for a cut-out)."""

    entry: DataFile
    texture: np.ndarray
    aspect: float
    full: np.ndarray | None = None
    photo: np.ndarray | None = None
    box: np.ndarray | None = None


def _pick_target(spec: RealClipSpec, rng: np.random.Generator,
                 library: SourceLibrary) -> tuple[DataFile, np.ndarray | None, float,
                                                  np.ndarray | None]:
    """(entry, cut-out pixels or None, aspect, photograph or None): the target's look first,
    since its aspect sets its box."""
    if spec.target == "cutout":
        entry = _pick_cutout(rng, library)
        full = library.cutout(entry)
        return entry, full, full.shape[1] / full.shape[0], None
    if not library.images:
        raise InputError(f"no image in the {library.split} split of {library.data_dir}")
    entry = library.images[int(rng.integers(len(library.images)))]
    photo = library.photo(entry)
    return entry, None, float(np.exp(rng.uniform(np.log(0.5), np.log(2.0)))), photo


def _clip_spec(spec: RealClipSpec, aspect: float) -> ClipSpec:
    """The generated-clip spec whose target path, camera and tags the composition follows."""
    total_scale = (1.0 + spec.scale_change) * (1.0 + spec.camera_zoom) - 1.0
    return ClipSpec(
        frames=spec.frames, width=spec.width, height=spec.height,
        target_size=_fitted_size(spec, aspect, total_scale), motion=spec.motion,
        scale_change=total_scale, distractor=spec.distractor, camera_jitter=spec.camera_jitter,
        camera_pan=spec.camera_pan, illumination_change=spec.illumination_change,
        occlusion=spec.occlusion, seed=spec.seed, aspect_change=spec.aspect_change,
        motion_blur=spec.motion_blur, absences=spec.absences,
    )


def _distractor(spec: RealClipSpec, clip_spec: ClipSpec, rng: np.random.Generator,
                library: SourceLibrary, look: _TargetLook, sizes: np.ndarray, boxes: np.ndarray,
                shake: np.ndarray, margin: float, sources: dict[str, str]) -> Layer:
    """A look-alike: another place of the target's photograph, or another cut-out of its kind
    (itself mirrored when it is the only one of its kind in the split)."""
    need_w, need_h = math.ceil(sizes[:, 0].max()), math.ceil(sizes[:, 1].max())
    if look.photo is not None and look.box is not None:
        other = textured_box(rng, look.photo, look.aspect, avoid=look.box)
        d_aspect = look.aspect
        picture = _cut(look.photo, other, need_w, need_h)
        sources["distractor"] = look.entry.file
    else:
        assert look.full is not None
        kin = library.lookalikes(look.entry)
        if kin:
            d_entry = kin[int(rng.integers(len(kin)))]
            picture = library.cutout(d_entry)
        else:
            d_entry, picture = look.entry, look.full[:, ::-1]
        d_aspect = picture.shape[1] / picture.shape[0]
        sources["distractor"] = d_entry.file
    area = sizes[:, 0] * sizes[:, 1] * rng.uniform(0.8, 1.2) ** 2
    d_sizes = np.stack([np.sqrt(area * d_aspect), np.sqrt(area / d_aspect)], axis=1)
    d_sizes = np.minimum(d_sizes, np.array([spec.width, spec.height]) - 2 * margin - 1)
    for _ in range(20):  # a start clear of the target, as in synthetic clips
        d_boxes = _boxes(_object_path(rng, clip_spec, d_sizes, margin) + shake, d_sizes)
        if not _overlap(boxes[0], d_boxes[0], inflate=1.5):
            break
    texture = _resized(np.ascontiguousarray(picture), math.ceil(d_sizes[:, 0].max()),
                       math.ceil(d_sizes[:, 1].max()))
    return Layer(texture, d_boxes)


def _occluder(spec: RealClipSpec, rng: np.random.Generator, library: SourceLibrary,
              look: _TargetLook, sizes: np.ndarray, boxes: np.ndarray,
              sources: dict[str, str]) -> Layer:
    """A cut-out of another kind that crosses the target in the middle third of the clip."""
    entry = _pick_cutout(rng, library, avoid={look.entry.category})
    sources["occluder"] = entry.file
    full = library.cutout(entry)
    start = int(0.35 * spec.frames)
    stop = max(int(0.65 * spec.frames), start + 1)
    middle = sizes[(start + stop) // 2]
    # Narrower than the target and taller: it covers a part, never all of it.
    fit = min(0.7 * middle[0] / full.shape[1], 1.6 * middle[1] / full.shape[0])
    o_w, o_h = full.shape[1] * fit, full.shape[0] * fit
    texture = _resized(full, max(1, math.ceil(o_w)), max(1, math.ceil(o_h)))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    lift = rng.uniform(-0.2, 0.2) * middle[1]
    return Layer(texture, crossing_boxes(boxes, start, stop, (o_w, o_h), side, lift))


def _backgrounds(spec: RealClipSpec, rng: np.random.Generator, library: SourceLibrary,
                 sources: dict[str, str]) -> list[np.ndarray]:
    """The frames of a video, or one photograph, that the camera looks at."""
    if spec.background == "video" and library.videos:
        video = library.videos[int(rng.integers(len(library.videos)))]
        start_frame = int(rng.integers(max(video.frames - spec.frames, 0) + 1))
        sources["background"] = video.file
        return library.video_frames(video, start_frame, spec.frames)
    if not library.images:
        raise InputError(f"no image in the {library.split} split of {library.data_dir}")
    entry = library.images[int(rng.integers(len(library.images)))]
    sources["background"] = entry.file
    return [library.photo(entry)]


def _sensor(spec: RealClipSpec, rng: np.random.Generator, frame: np.ndarray,
            gain: float) -> np.ndarray:
    """Darkness with its sensor noise, or the illumination ramp's gain alone."""
    noise_sigma = 2.0 + 8.0 * spec.darkness if spec.darkness > 0 else 0.0
    if noise_sigma > 0:
        noisy = frame.astype(np.float32) * np.float32(gain)
        noisy += np.float32(noise_sigma) * rng.standard_normal(frame.shape, np.float32)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    if gain != 1.0:
        return cv2.convertScaleAbs(frame, alpha=float(gain))
    return frame


def _toned_texture(texture: np.ndarray, gains: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """A new premultiplied BGRA texture whose colours are ``gains`` * c + ``shift``, kept in
    0..255 (both scaled by alpha, as the colours are)."""
    alpha = texture[..., 3:4]
    out = texture.copy()
    out[..., :3] = np.clip(texture[..., :3] * gains.astype(np.float32)
                           + alpha * shift.astype(np.float32), 0.0, 255.0 * alpha)
    return out


def _mean_colour(texture: np.ndarray) -> np.ndarray:
    """The alpha-weighted mean colour of a premultiplied BGRA texture."""
    weight = max(float(texture[..., 3].sum()), 1e-6)
    return texture[..., :3].reshape(-1, 3).sum(axis=0, dtype=np.float64) / weight


def _ground_colour(frame: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The mean colour of ``frame`` under ``box`` (before anything is pasted there)."""
    x, y, w, h = (float(v) for v in box)
    fh, fw = frame.shape[:2]
    x0, y0 = min(max(math.floor(x), 0), fw - 1), min(max(math.floor(y), 0), fh - 1)
    x1, y1 = max(min(math.ceil(x + w), fw), x0 + 1), max(min(math.ceil(y + h), fh), y0 + 1)
    return frame[y0:y1, x0:x1].reshape(-1, 3).mean(axis=0, dtype=np.float64)


def _draw_tones(spec: RealClipSpec, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray | None]:
    """(the target's per-channel gains, the ground's or None where the ground keeps its
    colours); both drawn whenever either tone is asked for, so each draws alike."""
    target_gains = np.exp(rng.uniform(-spec.recolour, spec.recolour, 3))
    ground_gains = np.exp(rng.uniform(-spec.recolour, spec.recolour, 3))
    return target_gains, ground_gains if spec.recolour > 0 else None


def _other_photo(rng: np.random.Generator, library: SourceLibrary,
                 sources: dict[str, str]) -> tuple[DataFile, np.ndarray]:
    """A photograph of the split, another than the background's where there is one."""
    pool = [e for e in library.images if e.file != sources.get("background")] or library.images
    entry = pool[int(rng.integers(len(pool)))]
    return entry, library.photo(entry)


def _covers(rng: np.random.Generator, library: SourceLibrary, plan: AbsencePlan,
            sources: dict[str, str]) -> list[Layer]:
    """An opaque crop of a photograph (a roof, a slab of ground) for each planned cover."""
    layers = []
    for index, (boxes, (c_w, c_h)) in enumerate(plan.covers, start=1):
        entry, photo = _other_photo(rng, library, sources)
        box = textured_box(rng, photo, c_w / c_h, share=COVER_SHARE)
        layers.append(Layer(_cut(photo, box, c_w, c_h), boxes))
        sources[f"cover {index}"] = entry.file
    return layers


def _cut_views(spec: RealClipSpec, rng: np.random.Generator, library: SourceLibrary,
               plan: AbsencePlan, drift: np.ndarray, sources: dict[str, str]
               ) -> dict[int, tuple[np.ndarray, float, np.ndarray]]:
    """For each frame of a planned cut: another photograph (reduced), its magnification and
    the source point at the frame's centre; the view drifts as the main one does."""
    views: dict[int, tuple[np.ndarray, float, np.ndarray]] = {}
    size = (spec.width, spec.height)
    for index, (start, stop) in enumerate(plan.cuts, start=1):
        entry, photo = _other_photo(rng, library, sources)
        scales, centres = _view_scales(spec, size, (photo.shape[1], photo.shape[0]), drift, rng)
        reduced, view_scales = _reduced(photo, scales)
        ratio = view_scales / scales
        for t in range(start, stop):
            views[t] = (reduced, float(view_scales[t]), centres[t] / ratio[t])
        sources[f"cut {index}"] = entry.file
    return views


def compose(spec: RealClipSpec, library: SourceLibrary) -> Composition:
    """Compose the clip ``spec`` describes from ``library``'s files (deterministic for a given
    spec and split; see the module docstring)."""
    rngs = _streams(spec.seed)
    sources: dict[str, str] = {}
    entry, full, aspect, photo = _pick_target(spec, rngs["target"], library)
    sources["target"] = entry.file
    clip_spec = _clip_spec(spec, aspect)
    frames_n, width, height = spec.frames, spec.width, spec.height
    sizes = _sizes(clip_spec)
    need_w, need_h = math.ceil(sizes[:, 0].max()), math.ceil(sizes[:, 1].max())
    if photo is not None:
        box = textured_box(rngs["target"], photo, aspect)
        look = _TargetLook(entry, _cut(photo, box, need_w, need_h), aspect, photo=photo, box=box)
    else:
        assert full is not None
        look = _TargetLook(entry, _resized(full, need_w, need_h), aspect, full=full)

    pan, shake = _camera_offsets(rngs["camera"], clip_spec)
    margin = 3.0 * spec.camera_jitter + 1.0
    boxes = _boxes(_object_path(rngs["path"], clip_spec, sizes, margin) + shake, sizes)
    plan: AbsencePlan | None = None
    drift = pan - shake
    if spec.absences:
        plan = plan_absences(clip_spec, rngs["absence"], sizes, boxes, shake, margin)
        boxes, drift = plan.boxes, drift + plan.camera
    distractor = (_distractor(spec, clip_spec, rngs["distractor"], library, look, sizes, boxes,
                              shake, margin, sources) if spec.distractor else None)
    occluder = (_occluder(spec, rngs["occluder"], library, look, sizes, boxes, sources)
                if spec.occlusion else None)
    target_texture = look.texture

    # The background, through the camera: the view drifts with the pan, and the shake moves
    # background and target alike.
    brng = rngs["background"]
    backgrounds = _backgrounds(spec, brng, library, sources)
    source_size = (backgrounds[0].shape[1], backgrounds[0].shape[0])
    scales, centres = _view_scales(spec, (width, height), source_size, drift, brng)
    # One reduction serves every frame of a photograph; a video's frames are reduced alike.
    reduced, view_scales = _reduced(backgrounds[0], scales)
    ratio = view_scales / scales
    gains = (1.0 - spec.illumination_change * _ramp(frames_n)) * (1.0 - spec.darkness)
    blur_directions = _motion_directions(boxes) if spec.motion_blur > 0 else None

    # Drawn only when asked for, so that clips without them compose as they always did.
    ground_tint: np.ndarray | None = None  # the ground's gains as a colour matrix
    if spec.recolour > 0 or spec.camouflage > 0:
        target_gains, ground_gains = _draw_tones(spec, rngs["tone"])
        shift = np.zeros(3)
        if spec.camouflage > 0:
            first = _render_view(reduced, view_scales[0], centres[0] / ratio[0], (width, height))
            ground = _ground_colour(first, boxes[0])
            if ground_gains is not None:
                ground = ground * ground_gains
            shift = spec.camouflage * (ground - _mean_colour(target_texture) * target_gains)
        target_texture = _toned_texture(target_texture, target_gains, shift)
        if distractor is not None:  # the look-alike keeps looking like the target
            distractor = Layer(_toned_texture(distractor.texture, target_gains, shift),
                               distractor.boxes)
        if ground_gains is not None:
            ground_tint = np.diag(ground_gains)
    covers: list[Layer] = []
    elsewhere: dict[int, tuple[np.ndarray, float, np.ndarray]] = {}
    if plan is not None:
        covers = _covers(rngs["elsewhere"], library, plan, sources)
        elsewhere = _cut_views(spec, rngs["elsewhere"], library, plan, drift, sources)
    target = Layer(target_texture, boxes if plan is None else plan.target_frames())
    layers = [layer for layer in (distractor, target, occluder, *covers) if layer is not None]

    frames: list[np.ndarray] = []
    for t in range(frames_n):
        if len(backgrounds) > 1 and t > 0:
            reduced = _reduced(backgrounds[t], scales)[0]
        if t in elsewhere:
            view, scale, centre = elsewhere[t]
            frame = _render_view(view, scale, centre, (width, height))
        else:
            frame = _render_view(reduced, view_scales[t], centres[t] / ratio[t], (width, height))
        if ground_tint is not None:
            frame = cv2.transform(frame, ground_tint)
        paste_layers(frame, layers, t)
        if blur_directions is not None and t > 0:
            kernel = _blur_kernel(spec.motion_blur, blur_directions[t])
            frame = cv2.filter2D(frame, -1, kernel, borderType=cv2.BORDER_REFLECT)
        frames.append(_sensor(spec, rngs["sensor"], frame, gains[t]))

    truth, absences = boxes.copy(), ()
    if plan is None:
        nowhere = np.zeros(frames_n, dtype=bool)
        tags = _attributes(clip_spec, boxes, nowhere, nowhere, nowhere)
    else:
        hidden, cut = plan.hidden(), plan.cut_frames()
        outside = ((boxes[:, 0] < 0) | (boxes[:, 1] < 0) | (boxes[:, 0] + boxes[:, 2] > width)
                   | (boxes[:, 1] + boxes[:, 3] > height))
        truth = _visible_part(boxes, width, height)
        truth[hidden | cut] = np.nan
        tags = _attributes(clip_spec, boxes, hidden, outside & ~cut, plan.excursion, cut)
        absences = absence_runs(truth, cut, hidden)
    if spec.camera_zoom and CAMERA_MOTION not in tags:
        tags.append(CAMERA_MOTION)
    if spec.darkness > 0:
        tags.append(LOW_ILLUMINATION)
    clip = Clip(frames=frames, boxes=truth, attributes=tags, spec=clip_spec,
                distractor_boxes=None if distractor is None else distractor.boxes,
                drawn_boxes=boxes, absences=absences)
    return Composition(clip, sources)
