"""Writes that fail as on a full disk, for the tests of what each command leaves behind.

``file_size_limit(n)`` is a ``preexec_fn`` for ``subprocess``: the child may not grow any file
beyond ``n`` bytes (RLIMIT_FSIZE), so every writer in it -- Python's, torch's, OpenCV's FFmpeg
-- meets a real failing write (EFBIG), as on a disk that fills up, without root or a small
file system. ``no_space(path_part)`` is the in-process twin: a monkeypatchable ``write`` that
raises ``OSError(ENOSPC)``.
"""

from __future__ import annotations

import errno
import os
import resource
import signal
from collections.abc import Callable


def file_size_limit(limit: int) -> Callable[[], None]:
    def apply() -> None:
        # Over the limit the kernel sends SIGXFSZ, which kills by default; ignored, the write
        # fails with EFBIG instead, which is what the program must handle.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def no_space_error() -> OSError:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
