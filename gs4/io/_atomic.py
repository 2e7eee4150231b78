"""Atomic file writing: a temporary file in the target folder, then ``os.replace``."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from gs4.errors import GS4Error


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None], *, what: str) -> Path:
    """Write ``path`` through ``write(file)`` so that it is either complete or untouched.

    The bytes go to a hidden temporary file in the same folder which is renamed over
    ``path`` only once ``write`` has returned and the data is flushed to disk; if anything
    fails, the temporary file is removed and an existing ``path`` stays as it was.
    Raises GS4Error naming the path when the folder is missing or not writable.
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise GS4Error(f"{path}: cannot write {what}: folder {folder} does not exist")
    if path.is_dir():
        raise GS4Error(f"{path}: cannot write {what}: a folder of that name exists")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise GS4Error(f"{path}: cannot write {what}: folder {folder} is not writable ({exc.strerror})") from exc
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise GS4Error(f"{path}: cannot write {what}: {exc.strerror or exc}") from exc
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path
