"""`read_only_unit_of_work` reads beside a writer that holds SQLite's write lock, where a
plain unit of work (BEGIN IMMEDIATE) waits for the lock, and it refuses every write before
it runs (it used to discard them silently)."""

from __future__ import annotations

import sqlite3
import time

import pytest
from sqlalchemy import func, insert, select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import holding_write_lock

from lfd_study.db import unit_of_work
from lfd_study.db.engine import (
    ReadOnlyWriteError,
    make_engine,
    make_session_factory,
    read_only_unit_of_work,
)
from lfd_study.db.models import AuditEvent


def _count(s: Session) -> int:
    return s.scalar(select(func.count()).select_from(AuditEvent)) or 0


def test_a_read_only_unit_reads_while_the_writer_holds_the_lock(sqlite_url: str) -> None:
    factory = make_session_factory(make_engine(sqlite_url))
    with holding_write_lock(factory):
        started = time.perf_counter()
        with read_only_unit_of_work(factory) as s:
            assert _count(s) == 0  # its snapshot: the writer's row is not committed yet
        assert time.perf_counter() - started < 1.0
        # A plain unit of work's BEGIN IMMEDIATE waits for the lock instead (here it gives
        # up after 0.2 s).
        other = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), timeout=0.2)
        other.isolation_level = None
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
        other.close()
    with read_only_unit_of_work(factory) as s:
        assert _count(s) == 1


def test_a_read_only_unit_refuses_every_write_before_it_runs(
    factory: sessionmaker[Session],
) -> None:
    def flushed(s: Session) -> None:
        s.add(AuditEvent(actor="test", action="refused", details={}))
        s.flush()

    def core(s: Session) -> None:
        s.execute(insert(AuditEvent).values(actor="test", action="refused", details={}))

    for write in (flushed, core):
        with (
            read_only_unit_of_work(factory) as s,
            pytest.raises(ReadOnlyWriteError, match="INSERT"),
        ):
            write(s)
    with unit_of_work(factory) as s:
        assert _count(s) == 0
        s.add(AuditEvent(actor="test", action="kept", details={}))  # the pool's connections
    with unit_of_work(factory) as s:  # are left as they were: a plain unit still writes
        assert _count(s) == 1
