"""Weights files: the one place the store writes them, atomically and named by content.

A weights file is written to a temporary file, fsynced and renamed to a name derived from
its content hash before the row naming it is committed: a row never points at a partial
file (an orphaned file after a crash is harmless).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomically(
    directory: Path, suffix: str, writer: Callable[[Path], None]
) -> tuple[Path, str]:
    """Write via `writer` to a temp file, fsync, rename to ``<sha256><suffix>``; fsync the dir.

    The returned path is absolute: rows outlive the working directory of the worker.
    """
    directory = directory.resolve()
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        writer(tmp)
        digest = hashlib.sha256()
        with open(tmp, "rb+") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        sha = digest.hexdigest()
        final = directory / f"{sha}{suffix}"
        os.replace(tmp, final)
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        return final, sha
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
