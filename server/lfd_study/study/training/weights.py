"""Policy weights: stored by content hash where every host reaches them, cached on disk.

A worker on one host trains; the web servers on others roll the policy out. What travels
between them is the database (or any store behind :class:`WeightsStore`, e.g. an
S3-compatible bucket keyed by the same hash): the worker puts the saved bytes in the
transaction that completes its job, so a policy row never names weights that are not
stored. Every host keeps a local copy (:class:`LocalWeights`) named by the hash, because
torch loads from a file and a policy is rolled out many times; a copy is written to a
temporary file, fsynced and renamed, and checked against its hash on the way in, so a
crash leaves at worst a ``.tmp-*`` file (removed when a worker starts).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import PolicyWeights

log = logging.getLogger(__name__)

SUFFIX = ".policy"
TEMP_PREFIX = ".tmp-"


class WeightsMissingError(RuntimeError):
    """No store holds weights with this hash (and no legacy file names them)."""


class WeightsStore(Protocol):
    """Where weights live, keyed by their SHA-256. `session` is the caller's transaction:
    the database store writes in it; a store elsewhere uploads before the commit (the key
    is the content, so an object left by a rolled-back transaction is harmless)."""

    name: str

    def put(self, session: Session, data: bytes) -> str:
        """Store `data` (idempotent); return its SHA-256."""
        ...

    def get(self, session: Session, sha256: str) -> bytes:
        """The bytes stored under `sha256`; :class:`WeightsMissingError` if none."""
        ...


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class DatabaseWeightsStore:
    """The default store: a `policy_weights` row per distinct content."""

    name = "database"

    def put(self, session: Session, data: bytes) -> str:
        sha = sha256_of(data)
        if session.get(PolicyWeights, sha) is not None:
            return sha
        try:  # another worker may store the same content concurrently: theirs is ours
            with session.begin_nested():
                session.add(PolicyWeights(sha256=sha, size_bytes=len(data), data=data))
                session.flush()
        except IntegrityError:
            if session.get(PolicyWeights, sha) is None:  # pragma: no cover
                raise
        return sha

    def get(self, session: Session, sha256: str) -> bytes:
        row = session.get(PolicyWeights, sha256)
        if row is None:
            raise WeightsMissingError(f"no stored weights with SHA-256 {sha256}")
        data = bytes(row.data)
        if sha256_of(data) != sha256:
            raise WeightsMissingError(f"the stored weights {sha256} do not match their hash")
        return data


DEFAULT_STORE: WeightsStore = DatabaseWeightsStore()


def write_atomically(
    directory: Path, suffix: str, writer: Callable[[Path], None]
) -> tuple[Path, str]:
    """Write via `writer` to a temp file, fsync, rename to ``<sha256><suffix>``; fsync the dir.

    The returned path is absolute: it outlives the working directory of the process.
    """
    directory = directory.resolve()
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=TEMP_PREFIX, suffix=suffix)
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


def remove_temp_files(directory: Path) -> int:
    """Delete the ``.tmp-*`` files a killed process left in `directory`; how many.

    Called when a worker starts: a temp file is only ever written by a live writer, and a
    worker that starts owns no writes yet. Another worker sharing the directory may be
    writing one right now, so only files older than a minute go.
    """
    if not directory.is_dir():
        return 0
    removed = 0
    cutoff = time.time() - 60
    for path in directory.glob(f"{TEMP_PREFIX}*"):
        with contextlib.suppress(FileNotFoundError):
            if path.stat().st_mtime < cutoff:
                path.unlink()
                removed += 1
    if removed:
        log.info("removed %d temporary file(s) left in %s", removed, directory)
    return removed


def default_cache_dir() -> Path:
    """A per-user cache for processes not told where to keep weights (tests, scripts)."""
    return Path(tempfile.gettempdir()) / f"lfd-study-weights-{os.getuid()}"


class LocalWeights:
    """This host's copies of stored weights, named ``<sha256>.policy`` in `directory`."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        directory: Path | None = None,
        store: WeightsStore = DEFAULT_STORE,
    ) -> None:
        self.factory = factory
        self.directory = (directory or default_cache_dir()).resolve()
        self.store = store

    def save(self, writer: Callable[[Path], None]) -> tuple[Path, bytes, str]:
        """Write new weights to the cache; returns (path, bytes, sha) for `store.put`."""
        path, sha = write_atomically(self.directory, SUFFIX, writer)
        return path, path.read_bytes(), sha

    def path(self, sha256: str, legacy_path: str | None = None) -> Path:
        """A local file holding the weights `sha256`, fetched from the store if needed.

        `legacy_path` is a pre-0400 row's file on the training host; used only when the
        store lacks the weights and the file is here.
        """
        cached = self.directory / f"{sha256}{SUFFIX}"
        if cached.is_file():
            return cached
        try:
            with unit_of_work(self.factory) as session:
                data = self.store.get(session, sha256)
        except WeightsMissingError:
            if legacy_path and Path(legacy_path).is_file():
                return Path(legacy_path)
            raise

        def write(target: Path) -> None:
            target.write_bytes(data)

        path, sha = write_atomically(self.directory, SUFFIX, write)
        if sha != sha256:  # pragma: no cover - get() checked the hash
            raise WeightsMissingError(f"fetched weights hash to {sha}, not {sha256}")
        return path
