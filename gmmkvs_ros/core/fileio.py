"""Atomic file writes: a failed or interrupted write never replaces what was there.

Every writer of the project goes through here: the data is written to a temporary file in
the destination folder (same file system, so ``os.replace`` is atomic), flushed and
optionally fsynced, then renamed over the destination. On any error the temporary file is
removed and the destination is untouched.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "fsync_dir"]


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
