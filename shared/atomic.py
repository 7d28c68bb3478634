"""Replacing a file whole, so that a reader (or a crash) never sees it half written."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def replace_atomically(path: str | Path, write: Callable[[Path], None], durable: bool = False) -> Path:
    """Have `write(tmp)` write the new contents to a temporary file beside `path`, then rename it over
    `path` (os.replace: atomic on one file system).  durable: fsync the temporary first, so the new
    contents survive a power cut, not only a crash.  On any failure the temporary is removed and the
    old file is left as it was; the error is raised."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        if durable:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
