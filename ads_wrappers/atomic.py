"""Atomic file writes: nothing a user saved is ever lost, left half-written, or left behind.

Every writer fills a file in the destination folder that has **no name** yet (Linux ``O_TMPFILE``),
flushes and fsyncs it, and only then links it to a temporary name and moves it over the destination
with :func:`os.replace` (atomic on POSIX and Windows); the folder is fsynced so the rename survives a
crash. A process killed at any moment while writing (even by ``SIGKILL``) therefore leaves nothing:
the kernel frees an unnamed file when its last descriptor closes. Where ``O_TMPFILE`` is unsupported
(other systems, some file systems), the data go to a named temporary file ``.NAME.XXXX.tmp`` instead;
a kill can leave that one behind, and the next write of the same destination removes it. On any
error an existing destination is left untouched.

JSON files are written by :func:`atomic_write_json` only, with one rule for what is not JSON already
(:func:`json_plain`): numpy scalars and arrays become numbers and lists, paths strings, tuples lists;
anything else raises a ``TypeError`` that names the file and the key path (never a ``repr`` string in
the file, which no reader could rebuild).

>>> import tempfile
>>> with tempfile.TemporaryDirectory() as folder:
...     target = atomic_write_text(Path(folder) / "note.txt", "hello")
...     print(target.read_text(), sorted(p.name for p in Path(folder).iterdir()))
hello ['note.txt']
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Mapping
from io import BufferedWriter, TextIOWrapper
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_writable_file",
    "fsync_dir",
    "json_plain",
    "json_text",
    "open_no_follow",
    "remove_stale_temporaries",
]

#: ``os.O_TMPFILE`` where the platform has it (Linux); tests set it to ``None`` to use the fallback.
O_TMPFILE: int | None = getattr(os, "O_TMPFILE", None)
_PROC_FD = "/proc/self/fd"
#: errno values meaning "this file system / kernel cannot create unnamed files here".
_NO_TMPFILE = {errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL, errno.ENOENT, errno.ENOSYS}


def atomic_write(path: str | os.PathLike[str], write: Callable[[BufferedWriter], Any], mode: int | None = None) -> Path:
    """Create or replace ``path`` with what ``write(file)`` writes into a binary file object.

    :param path: destination (parent folders are created)
    :param write: callable filling the open (seekable) binary file
    :param mode: permission bits; default: those of the existing file, else ``0o644``
    :return: the destination path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode is None:  # a link's target's mode is not copied: the link itself is replaced, never followed
        mode = path.stat().st_mode & 0o777 if path.exists() and not path.is_symlink() else 0o644
    remove_stale_temporaries(path)
    fd = _open_unnamed(path.parent)
    if fd is None:
        _write_named(path, write, mode)
    else:
        _write_unnamed(fd, path, write, mode)
    fsync_dir(path.parent)
    return path


def _open_unnamed(directory: Path) -> int | None:
    """A descriptor of a new unnamed file in ``directory``, or ``None`` where unsupported."""
    if O_TMPFILE is None or not os.path.isdir(_PROC_FD):  # naming it later needs /proc/self/fd
        return None
    try:
        return os.open(directory, O_TMPFILE | os.O_RDWR, 0o600)
    except OSError as err:
        if err.errno in _NO_TMPFILE:
            return None
        raise


def _lock(fd: int) -> None:
    """Mark a temporary file as in use (see :func:`remove_stale_temporaries`); released when it closes."""
    if fcntl is not None:
        with contextlib.suppress(OSError):  # e.g. file systems without locks: then only a kill's leftovers matter
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _write_unnamed(fd: int, path: Path, write: Callable[[BufferedWriter], Any], mode: int) -> None:
    """Fill the unnamed file ``fd``, then name it and move it over ``path``."""
    try:
        _lock(fd)  # so that the short-lived name below is never taken for a stale one
        with os.fdopen(fd, "wb", closefd=False) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.fchmod(fd, mode)
        try:
            _link_and_replace(fd, path)
        except OSError:  # naming unnamed files refused (e.g. some sandboxes): copy into a named one
            os.lseek(fd, 0, os.SEEK_SET)
            with os.fdopen(fd, "rb", closefd=False) as src:
                _write_named(path, lambda f: shutil.copyfileobj(src, f), mode)
    finally:
        os.close(fd)


def _link_and_replace(fd: int, path: Path) -> None:
    """Give the unnamed file ``fd`` a temporary name beside ``path``, then move it over ``path``."""
    dir_fd = os.open(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    tmp = f".{path.name}.{os.urandom(6).hex()}.tmp"
    try:
        # linkat(AT_SYMLINK_FOLLOW) of the /proc magic link; a dir_fd argument makes Python call linkat,
        # not link(), which would try to link the /proc symlink itself (EXDEV).
        os.link(f"{_PROC_FD}/{fd}", tmp, dst_dir_fd=dir_fd, follow_symlinks=True)
        try:
            os.replace(tmp, path.name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp, dir_fd=dir_fd)
            raise
    finally:
        os.close(dir_fd)


def _write_named(path: Path, write: Callable[[BufferedWriter], Any], mode: int) -> None:
    """Fallback: fill a named ``.NAME.XXXX.tmp`` beside ``path``, then move it over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        _lock(fd)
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


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the ``.NAME.*.tmp`` files that killed writers of ``path`` left beside it.

    A temporary file still locked by a live writer is kept (where file locks exist).

    :param path: the destination whose leftovers to remove
    :return: the files removed
    """
    path = Path(path)
    removed = []
    with contextlib.suppress(OSError):
        candidates = list(path.parent.glob(f".{_glob_escape(path.name)}.*.tmp"))
        for candidate in candidates:
            if candidate.is_file() and not _in_use(candidate):
                with contextlib.suppress(FileNotFoundError):
                    candidate.unlink()
                    removed.append(candidate)
    return removed


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _in_use(candidate: Path) -> bool:
    if fcntl is None:
        return False
    try:
        fd = os.open(candidate, os.O_RDONLY)
    except OSError:
        return True  # cannot tell: keep it
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def check_writable_file(path: str | os.PathLike[str]) -> Path:
    """Check, before any work, that :func:`atomic_write` can create or replace ``path``.

    The nearest existing ancestor folder must be a writable directory, and ``path`` must not be a
    directory.

    :param path: the destination
    :return: ``path``
    :raises ValueError: naming what is in the way (a file where a folder is needed, a folder where the
        file should go, a read-only folder); callers add the fix (which option to change)
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a file name.")
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"Cannot create {path}: {ancestor} is a file, not a folder.")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"Cannot create {path}: the folder {ancestor} is not writable.")
    return path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """:func:`atomic_write` of a bytes object."""
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """:func:`atomic_write` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


_JSON_SCALARS = (str, int, float, bool, type(None))


def json_plain(value: Any, where: str = "") -> Any:
    """``value`` as plain JSON values: dicts, lists, str, int, float, bool and ``None``.

    Numpy scalars become Python numbers (``.item()``), numpy arrays lists, ``os.PathLike`` objects strings
    and tuples lists; dict keys must be str, int, float, bool or ``None`` (as :func:`json.dumps` takes them).

    :param where: the key path of ``value`` in the document (for the error)
    :raises TypeError: for anything else, naming its key path (e.g. ``hyperparameters.policy_kwargs``), and
        for a dict or list that contains itself
    """
    return _plain(value, where, frozenset())


def _plain(value: Any, where: str, ancestors: frozenset[int]) -> Any:
    if isinstance(value, _JSON_SCALARS):
        return value
    if isinstance(value, Mapping | list | tuple | np.ndarray):
        if id(value) in ancestors:
            raise TypeError(f"cannot write JSON: {where or 'the document'} contains itself (a cycle)")
        ancestors = ancestors | {id(value)}
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if isinstance(key, np.generic):
                key = key.item()
            if not isinstance(key, _JSON_SCALARS):
                raise TypeError(f"{where or 'the document'} has a key of type {type(key).__name__}: {key!r:.80}")
            out[key] = _plain(item, f"{where}.{key}" if where else str(key), ancestors)
        return out
    if isinstance(value, list | tuple):
        return [_plain(item, f"{where}[{i}]", ancestors) for i, item in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where, ancestors)
    if isinstance(value, np.generic):
        return _plain(value.item(), where, ancestors)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(
        f"cannot write a {type(value).__name__} as JSON at {where or 'the top level'} ({value!r:.80}): "
        "record it as str, a number, bool, None, a list or a dict"
    )


def json_text(payload: Any, *, indent: int | None = 2, sort_keys: bool = False) -> str:
    """The JSON text :func:`atomic_write_json` writes (:func:`json_plain`'s values; a final newline when
    indented)."""
    text = json.dumps(json_plain(payload), indent=indent, sort_keys=sort_keys)
    return text + "\n" if indent is not None else text


def atomic_write_json(
    path: str | os.PathLike[str], payload: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> Path:
    """:func:`atomic_write` of a JSON document: every JSON file the library writes goes through here.

    :raises TypeError: naming ``path`` and the key path of a value that is not JSON (:func:`json_plain`);
        nothing is written then
    """
    try:
        text = json_text(payload, indent=indent, sort_keys=sort_keys)
    except TypeError as err:
        raise TypeError(f"{path}: {err}") from None
    return atomic_write_text(path, text)


def open_no_follow(path: str | os.PathLike[str], truncate: bool = False) -> TextIOWrapper:
    """Open (or create) the regular file ``path`` for reading and writing text, never through a symbolic link.

    For files written in place (a lock, a log appended to): a link planted at ``path`` would make the
    writer change its target, wherever it is.

    :param truncate: empty the file (``"w+"``); else keep its contents (``"r+"``, position at the start)
    :raises OSError: ``ELOOP`` when ``path`` is a symbolic link, ``EINVAL`` when it is not a regular file
        (a FIFO, a device)
    """
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags | getattr(os, "O_NONBLOCK", 0), 0o644)  # O_NONBLOCK: a FIFO never blocks the open
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        if truncate:
            os.ftruncate(fd, 0)
        return os.fdopen(fd, "r+")
    except BaseException:
        os.close(fd)
        raise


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
