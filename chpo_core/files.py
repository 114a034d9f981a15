"""Atomic file writes: a reader (or a crash) sees the old content or the new, never a part.

A temporary file in the target's folder is written, flushed and fsynced, renamed over the
target (``os.replace``, atomic on POSIX), and the folder is fsynced so that the rename
itself survives a power cut.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename,
    fsync of the folder): readers see the old content or the new, never a part."""
    payload = data.encode() if isinstance(data, str) else data
    return replace_atomically(Path(path), lambda f: f.write(payload))


def replace_atomically(path: Path, write: Callable[[IO[bytes]], Any]) -> Path:
    """Replace ``path`` with what ``write(f)`` writes into a temporary file ``f`` (opened
    ``w+b``, so the writer may read back what it wrote); ``path`` is untouched if it
    raises."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w+b") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
