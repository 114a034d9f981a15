"""Atomic file writes: a reader (or a crash) sees the old content or the new, never a part.

A temporary file in the target's folder is written, flushed and fsynced, renamed over the
target (``os.replace``, atomic on POSIX), and the folder is fsynced so that the rename
itself survives a power cut.
"""

from __future__ import annotations

import os
import secrets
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
    # os.open with 0o666 gives the permissions a plain open() would (the umask applies;
    # tempfile.mkstemp would make every run file owner-only).
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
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
        tmp.unlink(missing_ok=True)
        raise
    return path
