"""How many threads the engines may use: at most the cores this process may run on.

More intra-op threads than usable cores never helps a compute-bound graph, and onnxruntime
starts every one of them (a thousand spinning threads for ``--threads 1000``); a count beyond
a C int reaches onnxruntime's bindings as a TypeError. So the count is checked up front.
"""

from __future__ import annotations

import os

from ..errors import InputError


class ThreadCountError(InputError, ValueError):
    """A thread count out of range: a one-line ``MttError`` for the commands, and a
    ``ValueError`` for API callers."""


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask; the CPU count off Linux)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def check_threads(threads: int, what: str = "threads") -> int:
    """``threads`` if it is 0 (the engine chooses) or 1..usable cores; else ThreadCountError
    naming ``what`` (an option such as ``--threads``, or the API argument)."""
    if isinstance(threads, bool) or not isinstance(threads, int):
        raise ThreadCountError(f"{what} must be a whole number, got {threads!r}")
    cores = usable_cores()
    if threads < 0:
        raise ThreadCountError(f"{what} must be 0 (the engine chooses) or more, got {threads}")
    if threads > cores:
        raise ThreadCountError(
            f"{what} {threads}: more than the {cores} usable core{'s' if cores != 1 else ''} "
            f"of this machine (use 1..{cores}, or 0 to let the engine choose)"
        )
    return threads
