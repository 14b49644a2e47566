"""`read_only_unit_of_work` reads beside a writer that holds SQLite's write lock, where a
plain unit of work (BEGIN IMMEDIATE) waits for the lock, and it never keeps a write."""

from __future__ import annotations

import sqlite3
import time

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import holding_write_lock

from lfd_study.db import unit_of_work
from lfd_study.db.engine import make_engine, make_session_factory, read_only_unit_of_work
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


def test_what_a_read_only_unit_writes_is_discarded(factory: sessionmaker[Session]) -> None:
    with read_only_unit_of_work(factory) as s:
        s.add(AuditEvent(actor="test", action="discarded", details={}))
        s.flush()
        assert _count(s) == 1
    with unit_of_work(factory) as s:
        assert _count(s) == 0
