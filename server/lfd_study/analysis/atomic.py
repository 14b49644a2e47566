"""Atomic files for the analysis outputs (exports, reports, figures).

A reader of a report folder or an export bundle sees the old file or the complete new
one, never a partial write: every file is written to a temporary name next to its
destination, fsynced, and renamed onto it; a failed write leaves no temporary behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def atomic_path(dest: Path) -> Iterator[str]:
    """A temporary path next to `dest`, fsynced and renamed onto it if the block succeeds."""
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(dest: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """`open` for writing onto `dest` atomically; text modes are UTF-8 with newline=""."""
    binary = "b" in mode
    with (
        atomic_path(dest) as tmp,
        open(tmp, mode, newline=None if binary else "", encoding=None if binary else "utf-8") as fh,
    ):
        yield fh
