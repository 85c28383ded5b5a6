"""The backend a name picks (``--backend local|ray``): checked, not started.

Apart from ``backend.py`` so that the interface does not import its implementations, which
import it.
"""

from __future__ import annotations

from mtt_runtime.errors import InputError

from .backend import Backend
from .local_backend import LocalBackend
from .ray_backend import RayBackend

BACKENDS: tuple[str, ...] = ("local", "ray")


def make_backend(kind: str, workers: int | None = None, address: str | None = None) -> Backend:
    """The backend ``kind`` names (``local`` or ``ray``), checked but not started: a missing
    Ray is a one-line error naming the extra that installs it."""
    if kind == "local":
        if address:
            raise InputError("--address is for --backend ray (a Ray cluster's HOST:PORT)")
        return LocalBackend(workers)
    if kind == "ray":
        return RayBackend(workers, address)
    raise InputError(f"--backend {kind!r}: choose one of {', '.join(BACKENDS)}")
