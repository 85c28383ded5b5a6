"""The bytes of a target-state snapshot (``TargetState.to_bytes`` / ``from_bytes``).

Format 2: ``MAGIC``, one version byte, the SHA-256 of the payload, then the payload: NumPy's
.npz of the state's arrays (no pickle). The digest makes any damaged byte an error rather than
a silently different state; the arrays are then checked against each other (the network's
channel counts must agree) and for finite values, since a snapshot may come from anywhere.
Format 1 (a bare .npz, before the digest) is still read, with the same checks.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
import zlib

import numpy as np

MAGIC = b"MTTS"
VERSION = 2
_DIGEST = hashlib.sha256().digest_size
_HEADER = len(MAGIC) + 1 + _DIGEST
_FORMAT_NAMES = {1: "mtt-target-state-1", 2: "mtt-target-state-2"}
_ZIP_MAGIC = b"PK\x03\x04"
# Centre, size and step in frame pixels: far beyond any frame, a number is damage, not a state.
MAX_PIXELS = 1e7
_GEOMETRY = ("center", "size", "velocity")
_NETWORK = ("template", "memory", "previous", "history")


class SnapshotError(ValueError):
    """Bytes that are not an intact target-state snapshot (damaged, truncated, another file)."""


def encode(arrays: dict[str, np.ndarray]) -> bytes:
    """Format-2 bytes of a state's arrays (keys as :func:`decode` returns them)."""
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array(_FORMAT_NAMES[VERSION]), **arrays)
    payload = buffer.getvalue()
    return MAGIC + bytes([VERSION]) + hashlib.sha256(payload).digest() + payload


def decode(data: bytes) -> dict[str, np.ndarray]:
    """The checked arrays of a snapshot: center, size, velocity, frames, template, memory,
    previous, history and backbone0..k; :class:`SnapshotError` for anything else."""
    data = bytes(data)
    if data.startswith(_ZIP_MAGIC):
        return _check(_read_npz(data, 1))
    if len(data) < _HEADER or not data.startswith(MAGIC):
        raise SnapshotError("not a target-state snapshot")
    version = data[len(MAGIC)]
    if version != VERSION:
        raise SnapshotError(f"target-state snapshot of unknown format version {version}")
    digest, payload = data[len(MAGIC) + 1:_HEADER], data[_HEADER:]
    if hashlib.sha256(payload).digest() != digest:
        raise SnapshotError("target-state snapshot is damaged (checksum mismatch)")
    return _check(_read_npz(payload, version))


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


def _check(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    backbone = [f"backbone{i}" for i in range(sum(k.startswith("backbone") for k in arrays))]
    expected = {*_GEOMETRY, *_NETWORK, "frames", *backbone}
    if set(arrays) != expected or not backbone:
        missing = sorted(expected - set(arrays)) or ([] if backbone else ["backbone0"])
        extra = sorted(set(arrays) - expected)
        raise SnapshotError(f"not a target-state snapshot (missing {missing or 'nothing'}, "
                            f"unexpected {extra or 'nothing'})")
    for name in (*_GEOMETRY, *_NETWORK, *backbone):
        value = arrays[name]
        if value.dtype.kind != "f" or not np.isfinite(value).all():
            raise SnapshotError(f"target-state snapshot: {name} is not finite floating point")
    for name in _GEOMETRY:
        value = arrays[name]
        if value.shape != (2,) or np.abs(value).max() > MAX_PIXELS:
            raise SnapshotError(f"target-state snapshot: {name} {value!r} is not a pixel pair")
    if not (arrays["size"] > 0).all():
        raise SnapshotError(f"target-state snapshot: size {arrays['size']!r} is not positive")
    frames = arrays["frames"]
    if frames.shape != () or frames.dtype.kind not in "iu" or int(frames) < 0:
        raise SnapshotError(f"target-state snapshot: frames {frames!r} is not a count")
    _check_shapes(arrays, backbone)
    return arrays


def _check_shapes(arrays: dict[str, np.ndarray], backbone: list[str]) -> None:
    """The network's tensors must agree with each other: T_prev is a window like T_0, and the
    memory holds descriptors of T_0's channels."""
    template, previous = arrays["template"], arrays["previous"]
    memory, history = arrays["memory"], arrays["history"]
    problems = []
    if template.ndim != 3 or 0 in template.shape:
        problems.append(f"template shape {template.shape}")
    elif previous.shape != template.shape:
        problems.append(f"previous {previous.shape} != template {template.shape}")
    elif memory.ndim != 2 or memory.shape[0] < 1 or memory.shape[1] != template.shape[0]:
        problems.append(f"memory {memory.shape} for {template.shape[0]} template channels")
    if history.ndim != 2 or 0 in history.shape:
        problems.append(f"history shape {history.shape}")
    problems += [f"{k} shape {arrays[k].shape}" for k in backbone
                 if arrays[k].ndim != 2 or 0 in arrays[k].shape]
    if problems:
        raise SnapshotError(f"target-state snapshot: tensors do not fit ({'; '.join(problems)})")
