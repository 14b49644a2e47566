"""The SQLite writer lock: an exclusive ``flock`` the web servers' writer threads hold.

SQLite admits one writer per file. A writer that finds the lock taken sleeps in SQLite's
busy handler, in steps of 1, 2, 5 … up to 100 ms, however soon the lock is free. With two
web servers on one file (`docker/compose.yaml`'s topology on one host), each server's
writer thread (`db.lanes`: the live sockets' episode starts and ends and their group
commits) waits for the other's that way. A thread blocked on a ``flock`` is woken by the
kernel the moment the holder lets go.

So a writer thread (`take_writer_lock_in_this_thread`, called by `db.lanes`) takes an
exclusive ``flock`` on a sidecar file (``<database>-writer``) just before each ``BEGIN
IMMEDIATE`` and releases it once the COMMIT or ROLLBACK has returned (the write on disk).
SQLite's own lock still decides; the ``flock`` only orders the writer threads. A holder
that dies, even by SIGKILL, releases it with its file descriptors.

Every other writer (a request thread, a training worker, the CLI, the ``sqlite3`` shell)
keeps SQLite's busy handler. Measured at 40 sessions × 30 Hz on one server (issue 14): when
the request threads took the lock too, a page's request that writes (`GET
/api/participant/state`) no longer waited p99 1.2–1.5 s behind the group commits (0.3–0.5
s), but starts got slower (p50 81–162 ms against 70–102 ms) and the round trip's p99 too
(48–69 ms against 40–46 ms): the requests, served promptly, took the GIL from the event
loop and the writer thread. Where ``fcntl`` does not exist, nothing is locked.
"""

from __future__ import annotations

import os
import sqlite3
import threading

try:
    import fcntl
except ImportError:  # not POSIX: SQLite's lock and busy timeout alone
    fcntl = None  # type: ignore[assignment]


_this_thread = threading.local()


def take_writer_lock_in_this_thread() -> None:
    """Make this thread's SQLite write transactions hold the writer lock (`db.lanes`'s
    writer thread calls it once)."""
    _this_thread.takes = True


def this_thread_takes_writer_lock() -> bool:
    return bool(getattr(_this_thread, "takes", False))


def writer_lock_path(database: str) -> str:
    """The sidecar file whose ``flock`` the writer threads on `database` take turns on."""
    return f"{database}-writer"


class WriterLockConnection(sqlite3.Connection):
    """A pysqlite connection (the engine's ``factory``) that can hold the writer lock while
    it writes: `hold_writer_lock` before ``BEGIN IMMEDIATE`` (in a thread that takes it),
    released after the COMMIT or ROLLBACK returns, or when the connection closes."""

    _lock_fd: int | None = None
    _holding = False

    def hold_writer_lock(self, path: str) -> None:
        """Block (without the GIL) until no other writer thread of this file is in a
        transaction."""
        if fcntl is None or self._holding:
            return
        if self._lock_fd is None:
            self._lock_fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        fcntl.flock(self._lock_fd, fcntl.LOCK_EX)
        self._holding = True

    def _release_writer_lock(self) -> None:
        if self._holding and self._lock_fd is not None:
            self._holding = False
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)

    def commit(self) -> None:
        try:
            super().commit()
        finally:
            self._release_writer_lock()

    def rollback(self) -> None:
        try:
            super().rollback()
        finally:
            self._release_writer_lock()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self._release_writer_lock()
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None
