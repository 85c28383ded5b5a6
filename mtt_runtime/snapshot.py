"""The bytes of a target-state snapshot (``TargetState.to_bytes`` / ``from_bytes``).

Format 3: ``MAGIC``, one version byte, the SHA-256 of the payload, then the payload: NumPy's
.npz of the state's arrays (no pickle): the geometry, the frame count, what the first frame
fixed (its context side and channel mean), under the camera zoom the last frame in grey
(``zoom_gray``, uint8, and its downscale ``zoom_factor``), under the box refinement the first
frame's box in colour (``first_patch``, uint8 BGR; grey in older snapshots), under the
correlation filter its learnt spectra (``filter_numerator``, complex64, and
``filter_denominator``, float32), under the target's flow the last frame's grey window about
the target (``flow_gray``, uint8, with its corner ``flow_origin``), the target's last own
step (``flow_step``) and the flow's track of its centre (``flow_center``), each where one was
measured, and every state
tensor under ``state:<name>``, the names the model's manifest gives them. The digest makes any
damaged byte an error rather than a silently different state; the values are then checked (finite,
pixel-sized, positive sizes), since a snapshot may come from anywhere. Whether the tensors fit
a model is the tracker's check (``Tracker.advance``), as only it knows the model. Formats 1
and 2 (MT-Track's state by role, without the first frame's values) are still read.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
import zlib

import numpy as np

from .box_refine import STORE_SIDE
from .camera_zoom import ZOOM_SIDE
from .correlation_filter import CHANNELS, SIDE

MAGIC = b"MTTS"
VERSION = 3
_DIGEST = hashlib.sha256().digest_size
_HEADER = len(MAGIC) + 1 + _DIGEST
_FORMAT_NAMES = {1: "mtt-target-state-1", 2: "mtt-target-state-2", 3: "mtt-target-state-3"}
_ZIP_MAGIC = b"PK\x03\x04"
# Centre, size and step in frame pixels: far beyond any frame, a number is damage, not a state.
MAX_PIXELS = 1e7
_GEOMETRY = ("center", "size", "velocity")
_ZOOM = ("zoom_gray", "zoom_factor")  # both or neither: the camera zoom's last frame
_FILTER = ("filter_numerator", "filter_denominator")  # both or neither: the learnt filter
_FLOW = ("flow_gray", "flow_origin")  # both or neither: the target flow's last window
STATE_PREFIX = "state:"
# Formats 1 and 2 stored MT-Track's tensors by role; these are their manifest names.
_ROLE_NAMES = {"template": "template", "memory": "memory", "previous": "previous",
               "history": "history"}


class SnapshotError(ValueError):
    """Bytes that are not an intact target-state snapshot (damaged, truncated, another file)."""


def encode(arrays: dict[str, np.ndarray]) -> bytes:
    """Format-2 bytes of a state's arrays (keys as :func:`decode` returns them)."""
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array(_FORMAT_NAMES[VERSION]), **arrays)
    payload = buffer.getvalue()
    return MAGIC + bytes([VERSION]) + hashlib.sha256(payload).digest() + payload


def decode(data: bytes) -> dict[str, np.ndarray]:
    """The checked arrays of a snapshot: center, size, velocity, frames, context, fill and
    ``state:<name>`` per tensor; :class:`SnapshotError` for anything else."""
    data = bytes(data)
    if data.startswith(_ZIP_MAGIC):
        return _check(_upgrade(_read_npz(data, 1)))
    if len(data) < _HEADER or not data.startswith(MAGIC):
        raise SnapshotError("not a target-state snapshot")
    version = data[len(MAGIC)]
    if version not in _FORMAT_NAMES or version == 1:
        raise SnapshotError(f"target-state snapshot of unknown format version {version}")
    digest, payload = data[len(MAGIC) + 1:_HEADER], data[_HEADER:]
    if hashlib.sha256(payload).digest() != digest:
        raise SnapshotError("target-state snapshot is damaged (checksum mismatch)")
    arrays = _read_npz(payload, version)
    return _check(arrays if version == VERSION else _upgrade(arrays))


def _read_npz(payload: bytes, version: int) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    # A damaged archive raises whatever its first bad byte leads zipfile, zlib or NumPy to.
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise SnapshotError(f"not a target-state snapshot ({exc})") from None
    name = arrays.pop("format", None)
    if name is None or name.shape != () or str(name) != _FORMAT_NAMES[version]:
        raise SnapshotError("not a target-state snapshot (no format name)")
    if "velocity" not in arrays and version == 1:
        arrays["velocity"] = np.zeros(2)  # format 1 from before the motion lead: at rest
    return arrays


def _upgrade(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A format 1 or 2 state (MT-Track's tensors by role) in format 3's layout. The first
    frame's values are unknown there: context 0 and no fill, which MT-Track's rules never read."""
    backbone = [f"backbone{i}" for i in range(sum(k.startswith("backbone") for k in arrays))]
    expected = {*_GEOMETRY, "frames", *_ROLE_NAMES, *backbone}
    if set(arrays) != expected or not backbone:
        missing = sorted(expected - set(arrays)) or ([] if backbone else ["backbone0"])
        extra = sorted(set(arrays) - expected)
        raise SnapshotError(f"not a target-state snapshot (missing {missing or 'nothing'}, "
                            f"unexpected {extra or 'nothing'})")
    out = {k: arrays[k] for k in (*_GEOMETRY, "frames")}
    out.update({STATE_PREFIX + name: arrays[role] for role, name in _ROLE_NAMES.items()})
    out.update({f"{STATE_PREFIX}backbone_state{i + 1}": arrays[k]
                for i, k in enumerate(backbone)})
    out["context"] = np.array(0.0)
    return out


def _check(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    tensors = [k for k in arrays if k.startswith(STATE_PREFIX)]
    expected = {*_GEOMETRY, "frames", "context", *tensors}
    missing = sorted(expected - set(arrays))
    optional = {"fill", "first_patch", "flow_step", "flow_center", *_ZOOM, *_FILTER, *_FLOW}
    extra = sorted(set(arrays) - expected - optional)
    if missing or extra or not tensors:
        raise SnapshotError(f"not a target-state snapshot (missing {missing or 'nothing'}, "
                            f"unexpected {extra or 'nothing'}"
                            f"{'' if tensors else ', no state tensors'})")
    # The flow's step and track are pixel pairs like the geometry, where a snapshot has them.
    pairs = [*_GEOMETRY, *(k for k in ("flow_step", "flow_center") if k in arrays)]
    for name in (*pairs, "context", *tensors, *(["fill"] if "fill" in arrays else [])):
        value = arrays[name]
        if value.dtype.kind != "f" or not np.isfinite(value).all():
            raise SnapshotError(f"target-state snapshot: {name} is not finite floating point")
    for name in pairs:
        value = arrays[name]
        if value.shape != (2,) or np.abs(value).max() > MAX_PIXELS:
            raise SnapshotError(f"target-state snapshot: {name} {value!r} is not a pixel pair")
    if not (arrays["size"] > 0).all():
        raise SnapshotError(f"target-state snapshot: size {arrays['size']!r} is not positive")
    context = arrays["context"]
    if context.shape != () or not 0.0 <= float(context) <= MAX_PIXELS:
        raise SnapshotError(f"target-state snapshot: context {context!r} is not a side")
    if "fill" in arrays and arrays["fill"].shape != (3,):
        raise SnapshotError(f"target-state snapshot: fill {arrays['fill']!r} is not 3 values")
    _check_zoom(arrays)
    _check_first_patch(arrays)
    _check_filter(arrays)
    _check_flow(arrays)
    frames = arrays["frames"]
    if frames.shape != () or frames.dtype.kind not in "iu" or int(frames) < 0:
        raise SnapshotError(f"target-state snapshot: frames {frames!r} is not a count")
    empty = [f"{k[len(STATE_PREFIX):]} shape {arrays[k].shape}" for k in tensors
             if arrays[k].ndim == 0 or 0 in arrays[k].shape]
    if empty:
        raise SnapshotError(f"target-state snapshot: empty tensors ({'; '.join(empty)})")
    return arrays


def _pair_present(arrays: dict[str, np.ndarray], pair: tuple[str, str]) -> bool:
    """Whether both arrays of ``pair`` are there (neither: False); SnapshotError for one alone."""
    present = [k for k in pair if k in arrays]
    if present and len(present) != len(pair):
        raise SnapshotError(f"target-state snapshot: {present[0]} without its pair")
    return bool(present)


def _check_zoom(arrays: dict[str, np.ndarray]) -> None:
    if not _pair_present(arrays, _ZOOM):
        return
    gray, factor = arrays["zoom_gray"], arrays["zoom_factor"]
    if (gray.dtype != np.uint8 or gray.ndim != 2 or 0 in gray.shape
            or max(gray.shape) > ZOOM_SIDE):
        raise SnapshotError(f"target-state snapshot: zoom_gray {gray.dtype} {gray.shape} is "
                            f"not a grey image of at most {ZOOM_SIDE} pixels a side")
    if (factor.shape != () or factor.dtype not in (np.float32, np.float64)
            or not 0.0 < float(factor) <= 1.0):
        raise SnapshotError(f"target-state snapshot: zoom_factor {factor!r} is not in (0, 1]")


def _check_first_patch(arrays: dict[str, np.ndarray]) -> None:
    patch = arrays.get("first_patch")
    if patch is None:
        return
    # BGR, or grey as older snapshots hold it (box_refine matches those in grey).
    channels_ok = patch.ndim == 2 or (patch.ndim == 3 and patch.shape[2] == 3)
    if (patch.dtype != np.uint8 or not channels_ok or 0 in patch.shape[:2]
            or max(patch.shape[:2]) > STORE_SIDE):
        raise SnapshotError(f"target-state snapshot: first_patch {patch.dtype} {patch.shape} is "
                            f"not a BGR or grey image of at most {STORE_SIDE} pixels a side")


def _check_filter(arrays: dict[str, np.ndarray]) -> None:
    if not _pair_present(arrays, _FILTER):
        return
    numerator, denominator = arrays["filter_numerator"], arrays["filter_denominator"]
    shape = (SIDE, SIDE)
    if (numerator.dtype != np.complex64 or numerator.shape != (CHANNELS, *shape)
            or not np.isfinite(numerator).all()):
        raise SnapshotError(f"target-state snapshot: filter_numerator {numerator.dtype} "
                            f"{numerator.shape} is not {CHANNELS} finite complex spectra of "
                            f"{shape}")
    if (denominator.dtype != np.float32 or denominator.shape != shape
            or not np.isfinite(denominator).all() or (denominator < 0).any()):
        raise SnapshotError(f"target-state snapshot: filter_denominator {denominator.dtype} "
                            f"{denominator.shape} is not a non-negative finite spectrum of "
                            f"{shape}")


def _check_flow(arrays: dict[str, np.ndarray]) -> None:
    if not _pair_present(arrays, _FLOW):
        return
    gray, origin = arrays["flow_gray"], arrays["flow_origin"]
    if gray.dtype != np.uint8 or gray.ndim != 2 or 0 in gray.shape:
        raise SnapshotError(f"target-state snapshot: flow_gray {gray.dtype} {gray.shape} is "
                            "not a grey image")
    if (origin.dtype.kind not in "iu" or origin.shape != (2,) or (origin < 0).any()
            or origin.max() > MAX_PIXELS):
        raise SnapshotError(f"target-state snapshot: flow_origin {origin!r} is not a corner "
                            "in the frame")
