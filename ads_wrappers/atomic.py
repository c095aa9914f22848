"""Atomic file writes: nothing a user saved is ever lost or left half-written.

Every writer goes to a temporary file in the destination folder, is flushed and fsynced, and
then replaces the destination with :func:`os.replace` (atomic on POSIX and Windows); the folder is
fsynced so the rename survives a crash. On any error the temporary file is removed and an
existing destination is left untouched.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any], mode: int | None = None) -> Path:
    """Create or replace ``path`` with what ``write(file)`` writes into a binary file object.

    :param path: destination (parent folders are created)
    :param write: callable filling the open temporary file
    :param mode: permission bits; default: those of the existing file, else ``0o644``
    :return: the destination path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode is None:
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """:func:`atomic_write` of a bytes object."""
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """:func:`atomic_write` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], payload: Any, **dump_kwargs: Any) -> Path:
    """:func:`atomic_write` of a JSON document (``indent=2`` unless given)."""
    dump_kwargs.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(payload, **dump_kwargs))


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """Make a rename in ``directory`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
