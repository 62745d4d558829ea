"""Atomic file writes: a failed or interrupted write never replaces what was there.

Every writer of the project goes through here: the data is written to a temporary file in
the destination folder (same file system, so ``os.replace`` is atomic), flushed and
optionally fsynced, then renamed over the destination. On any error the temporary file is
removed and the destination is untouched.

:func:`jsonable` is the one conversion of results (numpy values, paths, NaN) to data
``json.dumps`` writes as strict JSON.
"""
from __future__ import annotations

import errno
import math
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "fsync_dir", "jsonable",
           "read_regular_file"]


@contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str = ".tmp", fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it over ``path`` when the block succeeds.

    For writers that need a file name (``np.savez``, ``fig.savefig``, a model's ``save``).
    The temporary file exists (empty) when the block starts.

    Parameters
    ----------
    path : path-like
        Final destination. Its folder is created when missing.
    suffix : str
        Suffix of the temporary name (some writers choose the format by extension).
    fsync : bool
        Flush the file to disk before the rename, and the folder entry after it.
    """
    dest = Path(path)
    _refuse_special(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        fsync_dir(dest.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path`` as a Path."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, fsync: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path`` as a Path."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def fsync_dir(folder: str | os.PathLike) -> None:
    """Make renames in ``folder`` durable (ignored where the file system refuses it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _refuse_special(dest: Path) -> None:
    """Raise when ``dest`` exists and is a device, FIFO or socket.

    ``os.replace`` would swap such a node for a regular file: a model_path of /dev/null
    (or any device, when run as root) must be refused, not destroyed. A symbolic link is
    replaced itself (its target is left alone), like a regular file.
    """
    try:
        mode = os.lstat(dest).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode) or stat.S_ISDIR(mode)):
        raise OSError(errno.EEXIST, "it exists and is not a regular file (a device, FIFO or "
                      "socket); refusing to replace it", str(dest))


def read_regular_file(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``, read without ever blocking.

    The file is opened non-blocking and checked with ``fstat`` on the open descriptor, so a
    FIFO (which would block the reader until a writer appears), a device such as /dev/zero
    (endless) or an oversized file is refused before anything is read, whatever symbolic
    links point at it.

    Raises
    ------
    FileNotFoundError, IsADirectoryError, PermissionError
        As ``open`` does.
    OSError
        Not a regular file, larger than ``max_bytes``, or growing while read (the message
        says which).
    """
    fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(errno.EISDIR, "is a directory", os.fspath(path))
        if not stat.S_ISREG(st.st_mode):
            raise OSError(errno.EINVAL, "not a regular file (a device, FIFO or socket)",
                          os.fspath(path))
        if st.st_size > max_bytes:
            raise OSError(errno.EFBIG, f"{st.st_size} bytes, more than the {max_bytes} "
                          "accepted", os.fspath(path))
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=True) as fh:
            fd = -1
            data = fh.read(st.st_size + 1)  # +1: notice a file that grew meanwhile
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > st.st_size:  # grew while being read: not the file that was checked
        raise OSError(errno.EAGAIN, "grew while being read (still being written?)", os.fspath(path))
    return data


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy values as Python ones, paths as text and NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return str(obj)
