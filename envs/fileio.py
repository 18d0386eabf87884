"""Atomic file writes: a reader, or a crash, never sees a half-written file."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, suffix: str = ".tmp"):
    """Yields a temporary file name beside `path`; on success it is fsynced and renamed over
    `path` (and the directory fsynced), on any error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp_name
        with open(tmp_name, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp_name, 0o666 & ~_umask())   # mkstemp makes 0600; give the usual permissions
        os.replace(tmp_name, path)
    except BaseException:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the rename itself durable
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def write_json(path: str | os.PathLike, payload) -> None:
    """`payload` as indented JSON at `path`, written atomically."""
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(payload, f, indent=2)
