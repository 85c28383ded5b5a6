"""The bytes of a target-state snapshot (``TargetState.to_bytes`` / ``from_bytes``).

Format 4: ``MAGIC``, one version byte, the SHA-256 of the payload, then the payload: NumPy's
.npz of the state's arrays (no pickle): the geometry, the frame count, what the first frame
fixed (its context side and channel mean), the digest of the model that made it (``model``),
every state tensor under ``state:<name>`` (the
names the model's manifest gives them), the background's last frame under ``background:<array>``,
the presence rule's state under ``presence:<array>`` and each aid's state under
``aid:<aid>:<array>``, the arrays its state class names
(``mtt_runtime.aids``; the class checks their values). The digest makes any damaged byte an
error rather than a silently different state; the values are then checked (finite,
pixel-sized, positive sizes), since a snapshot may come from anywhere. Whether the tensors fit
a model is the tracker's check (``Tracker.advance``), as only it knows the model. Format 3
(each aid's arrays under names of their own) and formats 1 and 2 (MT-Track's state by role,
without the first frame's values) are still read.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
import zlib
from collections.abc import Mapping

import numpy as np

from .aids.base import MAX_PIXELS, AidState, check_pixel_pair
from .aids.registry import BACKGROUND, state_type
from .presence import Presence

MAGIC = b"MTTS"
VERSION = 4
_DIGEST = hashlib.sha256().digest_size
_HEADER = len(MAGIC) + 1 + _DIGEST
_FORMAT_NAMES = {1: "mtt-target-state-1", 2: "mtt-target-state-2", 3: "mtt-target-state-3",
                 4: "mtt-target-state-4"}
_ZIP_MAGIC = b"PK\x03\x04"
_GEOMETRY = ("center", "size", "velocity")
STATE_PREFIX = "state:"
AID_PREFIX = "aid:"
BACKGROUND_PREFIX = BACKGROUND + ":"
PRESENCE_PREFIX = "presence:"
# Format 3's names of the aids' arrays, and where format 4 keeps them.
_FORMAT3_NAMES = {
    "zoom_gray": BACKGROUND_PREFIX + "gray", "zoom_factor": BACKGROUND_PREFIX + "factor",
    "first_patch": AID_PREFIX + "box_refine:patch",
    "filter_numerator": AID_PREFIX + "correlation_filter:numerator",
    "filter_denominator": AID_PREFIX + "correlation_filter:denominator",
    "flow_gray": AID_PREFIX + "target_flow:gray", "flow_origin": AID_PREFIX + "target_flow:origin",
    "flow_step": AID_PREFIX + "target_flow:step", "flow_center": AID_PREFIX + "target_flow:center",
}
# Formats 1 and 2 stored MT-Track's tensors by role; these are their manifest names.
_ROLE_NAMES = {"template": "template", "memory": "memory", "previous": "previous",
               "history": "history"}


class SnapshotError(ValueError):
    """Bytes that are not an intact target-state snapshot (damaged, truncated, another file)."""


def encode(arrays: dict[str, np.ndarray]) -> bytes:
    """The current format's bytes of a state's arrays (keys as :func:`decode` returns them)."""
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array(_FORMAT_NAMES[VERSION]), **arrays)
    payload = buffer.getvalue()
    return MAGIC + bytes([VERSION]) + hashlib.sha256(payload).digest() + payload


def decode(data: bytes) -> dict[str, np.ndarray]:
    """The checked arrays of a snapshot: center, size, velocity, frames, context, fill and
    ``state:<name>`` per tensor; :class:`SnapshotError` for anything else."""
    return decode_state(data)[0]


def decode_state(data: bytes) -> tuple[dict[str, np.ndarray], AidState | None,
                                       dict[str, AidState], Presence | None]:
    """(the checked arrays, the background frame, the aid states, the presence) of a
    snapshot, each state made once by its class's own check; :class:`SnapshotError` for
    anything else."""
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
    if version == 3:
        arrays = {_FORMAT3_NAMES.get(k, k): v for k, v in arrays.items()}
    return _check(arrays if version >= 3 else _upgrade(arrays))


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
    """A format 1 or 2 state (MT-Track's tensors by role) in the current layout. The first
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


def aid_arrays(background: AidState | None, aids: Mapping[str, AidState],
               presence: Presence | None = None) -> dict[str, np.ndarray]:
    """The snapshot arrays of a state's background frame, aid states and presence."""
    out = {} if background is None else {BACKGROUND_PREFIX + k: v
                                         for k, v in background.arrays().items()}
    for name, state in aids.items():
        out.update({f"{AID_PREFIX}{name}:{k}": v for k, v in state.arrays().items()})
    if presence is not None:
        out.update({PRESENCE_PREFIX + k: v for k, v in presence.arrays().items()})
    return out


def aid_states(arrays: Mapping[str, np.ndarray]
               ) -> tuple[AidState | None, dict[str, AidState], Presence | None]:
    """(background frame, aid states by name, presence) of a decoded snapshot;
    :class:`SnapshotError` for an unknown aid or arrays its state class refuses."""
    grouped: dict[str, dict[str, np.ndarray]] = {}
    kept: dict[str, dict[str, np.ndarray]] = {}
    for key, value in arrays.items():
        for prefix in (BACKGROUND_PREFIX, PRESENCE_PREFIX):
            if key.startswith(prefix):
                kept.setdefault(prefix, {})[key[len(prefix):]] = value
        if key.startswith(AID_PREFIX):
            name, _, field = key[len(AID_PREFIX):].partition(":")
            grouped.setdefault(name, {})[field] = value
    states: dict[str, AidState] = {}
    for name, fields in grouped.items():
        kind = state_type(name)
        if kind is None or name == BACKGROUND:
            raise SnapshotError(f"target-state snapshot: state of an unknown aid {name!r}")
        states[name] = _restored(name, kind, fields)
    background = (_restored(BACKGROUND, state_type(BACKGROUND), kept[BACKGROUND_PREFIX])
                  if BACKGROUND_PREFIX in kept else None)
    presence = (_restored("presence", Presence, kept[PRESENCE_PREFIX])
                if PRESENCE_PREFIX in kept else None)
    return background, states, presence  # type: ignore[return-value]


def _restored(name: str, kind: type | None, fields: dict[str, np.ndarray]) -> object:
    assert kind is not None
    try:
        return kind.from_arrays(fields)
    except (TypeError, ValueError) as exc:
        raise SnapshotError(f"target-state snapshot: {name}: {exc}") from None


def _check(arrays: dict[str, np.ndarray]
           ) -> tuple[dict[str, np.ndarray], AidState | None, dict[str, AidState],
                      Presence | None]:
    tensors = [k for k in arrays if k.startswith(STATE_PREFIX)]
    expected = {*_GEOMETRY, "frames", "context", *tensors}
    missing = sorted(expected - set(arrays))
    extra = sorted(k for k in set(arrays) - expected - {"fill", "model"}
                   if not k.startswith((AID_PREFIX, BACKGROUND_PREFIX, PRESENCE_PREFIX)))
    if missing or extra or not tensors:
        raise SnapshotError(f"not a target-state snapshot (missing {missing or 'nothing'}, "
                            f"unexpected {extra or 'nothing'}"
                            f"{'' if tensors else ', no state tensors'})")
    for name in (*_GEOMETRY, "context", *tensors, *(["fill"] if "fill" in arrays else [])):
        value = arrays[name]
        if value.dtype.kind != "f" or not np.isfinite(value).all():
            raise SnapshotError(f"target-state snapshot: {name} is not finite floating point")
    for name in _GEOMETRY:
        try:
            check_pixel_pair(name, arrays[name])
        except ValueError as exc:
            raise SnapshotError(f"target-state snapshot: {exc}") from None
    if not (arrays["size"] > 0).all():
        raise SnapshotError(f"target-state snapshot: size {arrays['size']!r} is not positive")
    context = arrays["context"]
    if context.shape != () or not 0.0 <= float(context) <= MAX_PIXELS:
        raise SnapshotError(f"target-state snapshot: context {context!r} is not a side")
    if "fill" in arrays and arrays["fill"].shape != (3,):
        raise SnapshotError(f"target-state snapshot: fill {arrays['fill']!r} is not 3 values")
    model = arrays.get("model")
    if model is not None and (model.shape != () or model.dtype.kind != "U"
                              or not re.fullmatch(r"[0-9a-f]{16}", str(model))):
        raise SnapshotError(f"target-state snapshot: model {model!r} is not a model digest")
    background, aids, presence = aid_states(arrays)  # each checked by its own class
    frames = arrays["frames"]
    if frames.shape != () or frames.dtype.kind not in "iu" or int(frames) < 0:
        raise SnapshotError(f"target-state snapshot: frames {frames!r} is not a count")
    empty = [f"{k[len(STATE_PREFIX):]} shape {arrays[k].shape}" for k in tensors
             if arrays[k].ndim == 0 or 0 in arrays[k].shape]
    if empty:
        raise SnapshotError(f"target-state snapshot: empty tensors ({'; '.join(empty)})")
    return arrays, background, aids, presence
