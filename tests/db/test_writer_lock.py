"""The SQLite writer lock (`db.writer_lock`): held by exactly the write transactions of a
thread that takes it (the database lanes' writer thread), from before BEGIN IMMEDIATE until
their COMMIT or ROLLBACK, and never left behind by a failed BEGIN or a killed process."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
import signal
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db import engine as engine_module
from lfd_study.db import unit_of_work
from lfd_study.db.engine import make_engine, make_session_factory, read_only_unit_of_work
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.db.models import AuditEvent
from lfd_study.db.writer_lock import (
    take_writer_lock_in_this_thread,
    this_thread_takes_writer_lock,
    writer_lock_path,
)


@pytest.fixture
def writer_thread() -> Iterator[None]:
    """Run the test as the lanes' writer thread runs (reset afterwards: pytest's thread
    runs every test)."""
    from lfd_study.db import writer_lock

    take_writer_lock_in_this_thread()
    yield
    writer_lock._this_thread.takes = False


def _lock_file(sqlite_url: str) -> str:
    return writer_lock_path(sqlite_url.removeprefix("sqlite:///"))


@contextmanager
def _probe(sqlite_url: str) -> Iterator[int]:
    fd = os.open(_lock_file(sqlite_url), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        yield fd
    finally:
        os.close(fd)


def _free(fd: int) -> bool:
    """Whether nobody holds the writer lock (taken and let go at once if so)."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    fcntl.flock(fd, fcntl.LOCK_UN)
    return True


def _audit(s: Session, action: str) -> None:
    s.add(AuditEvent(actor="test", action=action, details={}))
    s.flush()


def _count(factory: sessionmaker[Session]) -> int:
    with read_only_unit_of_work(factory) as s:
        return s.scalar(select(func.count()).select_from(AuditEvent)) or 0


@pytest.mark.usefixtures("writer_thread")
def test_a_write_transaction_holds_the_lock_until_its_commit(sqlite_url: str) -> None:
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:  # creates the sidecar file on the first write
        _audit(s, "first")
    with _probe(sqlite_url) as fd:
        assert _free(fd)
        with unit_of_work(factory) as s:
            _audit(s, "second")
            assert not _free(fd)
        assert _free(fd)
        held_before_the_rollback = []
        with contextlib.suppress(RuntimeError), unit_of_work(factory) as s:
            _audit(s, "rolled back")
            held_before_the_rollback.append(not _free(fd))
            raise RuntimeError("abandon")
        assert held_before_the_rollback == [True]
        assert _free(fd)
    assert _count(factory) == 2


@pytest.mark.usefixtures("writer_thread")
def test_a_read_only_unit_of_work_takes_no_lock(sqlite_url: str) -> None:
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:
        _audit(s, "first")
    with _probe(sqlite_url) as fd, read_only_unit_of_work(factory) as s:
        assert s.scalar(select(func.count()).select_from(AuditEvent)) == 1
        assert _free(fd)


@pytest.mark.usefixtures("writer_thread")
def test_a_begin_that_fails_lets_the_lock_go(
    sqlite_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(engine_module, "BUSY_TIMEOUT_MS", 100)
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:
        _audit(s, "first")
    # A tool that writes without the writer lock (the sqlite3 shell) holds SQLite's own.
    tool = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), isolation_level=None)
    tool.execute("BEGIN IMMEDIATE")
    try:
        with pytest.raises(Exception, match="locked"), unit_of_work(factory) as s:
            _audit(s, "refused")
        with _probe(sqlite_url) as fd:
            assert _free(fd)
    finally:
        tool.execute("ROLLBACK")
        tool.close()
    with unit_of_work(factory) as s:
        _audit(s, "after")
    assert _count(factory) == 2


def test_only_the_lanes_writer_thread_takes_it(sqlite_url: str) -> None:
    """Request threads, workers and the CLI keep SQLite's busy handler (see the module's
    docstring for why); the lanes' writer thread, bulk and interactive work alike, holds it."""
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:
        _audit(s, "first")
    assert not this_thread_takes_writer_lock()
    with _probe(sqlite_url) as fd:
        with unit_of_work(factory) as s:
            _audit(s, "from a request thread")
            assert _free(fd)

        def held() -> bool:
            with unit_of_work(factory) as s:
                _audit(s, "from the writer thread")
                return not _free(fd)

        lanes = DatabaseLanes(single_writer=True)
        try:
            assert asyncio.run(lanes.bulk(held))
            assert asyncio.run(lanes.interactive(held))
        finally:
            lanes.shutdown()
        assert _free(fd)
    assert _count(factory) == 4


HOLDER = """
import sys, time
from lfd_study.db import unit_of_work
from lfd_study.db.writer_lock import take_writer_lock_in_this_thread
take_writer_lock_in_this_thread()
from lfd_study.db.engine import make_engine, make_session_factory
from lfd_study.db.models import AuditEvent
factory = make_session_factory(make_engine(sys.argv[1]))
with unit_of_work(factory) as s:
    s.add(AuditEvent(actor="holder", action="never committed", details={}))
    s.flush()
    print("holding", flush=True)
    time.sleep(600)
"""


def test_a_killed_writer_releases_the_lock_and_its_write_is_gone(sqlite_url: str) -> None:
    factory = make_session_factory(make_engine(sqlite_url))
    with unit_of_work(factory) as s:
        _audit(s, "first")
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, sqlite_url], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None
        assert holder.stdout.readline().strip() == "holding"
        with _probe(sqlite_url) as fd:
            assert not _free(fd)
            holder.send_signal(signal.SIGKILL)
            holder.wait(timeout=10)
            assert _free(fd)
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
        if holder.stdout is not None:
            holder.stdout.close()
    with unit_of_work(factory) as s:
        _audit(s, "after the kill")
    assert _count(factory) == 2
