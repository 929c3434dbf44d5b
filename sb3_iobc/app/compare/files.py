"""Crash-safe writes for compare's files: after a kill, a file is its complete old version or its complete new one.

A SIGKILL, a full disk or an exception in the middle of a write must never leave a truncated checkpoint, run or
table behind, because the next run would trust it (or crash on it). Every file is written to ``<name>.tmp`` in
the same folder (the same file system, so the rename is atomic), flushed to disk, and only then renamed over the
old one with :func:`os.replace`. A failed write removes its temporary file; one left by a kill is harmless (nothing
reads ``*.tmp``) and is removed by the next run.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

TMP_SUFFIX = ".tmp"


def temporary_path(path: Path) -> Path:
    """Where :func:`atomic_file` writes ``path`` before renaming it into place."""
    return path.with_name(path.name + TMP_SUFFIX)


@contextmanager
def atomic_file(path: Path, previous: Path | None = None) -> Iterator[BinaryIO]:
    """A binary file (opened for reading too, as :mod:`zipfile` appends need) that replaces ``path`` on success.

    :param path: the file to (re)place
    :param previous: if given and ``path`` exists, ``path`` is moved there first (replacing it), so the last good
        version survives the new one: a later reader that finds the new one damaged can fall back to it
    """
    tmp = temporary_path(path)
    try:
        with open(tmp, "w+b") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())  # the data must be on disk before the rename makes it the file
        if previous is not None and path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)


def write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically."""
    with atomic_file(path) as f:
        f.write(data)


def write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically."""
    write_bytes(path, text.encode())


def _sync_folder(folder: Path) -> None:
    """Make the renames themselves durable (POSIX); a no-op where a folder cannot be opened (Windows)."""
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
