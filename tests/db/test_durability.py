"""The connection settings and database-level guarantees the store relies on."""

from __future__ import annotations

import threading

import pytest
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PG_URL, PROTOCOLS

from lfd_study.db import make_engine, unit_of_work
from lfd_study.db.engine import DurabilityError, check_postgres_durability
from lfd_study.db.models import AuditEvent, ParticipantSession
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.kernel.audit import audit
from lfd_study.study.protocol import load_protocol
from lfd_study.study.sessions import open_session


def _pilot_participant(factory: sessionmaker[Session]) -> int:
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    with unit_of_work(factory) as s:
        st = create_study(s, protocol, source)
        return enrol(s, st.id, 1)[0].participant_id


def test_sqlite_pragmas_on_every_connection(tmp_path: object) -> None:
    eng = make_engine(f"sqlite:///{tmp_path}/p.sqlite3")
    with eng.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 5000
    eng.dispose()


def test_sqlite_in_memory_refused() -> None:
    with pytest.raises(ValueError, match="SQLite file"):
        make_engine("sqlite://")


def test_sqlite_transactions_begin_immediate(tmp_path: object) -> None:
    """A second writer waits for the first instead of failing with 'database is locked'."""
    eng = make_engine(f"sqlite:///{tmp_path}/w.sqlite3")
    with eng.begin() as conn:
        conn.exec_driver_sql("CREATE TABLE t (x INTEGER)")
    order: list[str] = []
    first_has_lock = threading.Event()

    def first() -> None:
        with eng.begin() as conn:
            conn.exec_driver_sql("SELECT count(*) FROM t").scalar()  # holds RESERVED already
            first_has_lock.set()
            threading.Event().wait(0.3)
            conn.exec_driver_sql("INSERT INTO t VALUES (1)")
            order.append("first")

    thread = threading.Thread(target=first)
    thread.start()
    first_has_lock.wait()
    with eng.begin() as conn:  # BEGIN IMMEDIATE blocks here until `first` commits
        count = conn.exec_driver_sql("SELECT count(*) FROM t").scalar()
        conn.exec_driver_sql("INSERT INTO t VALUES (2)")
        order.append("second")
    thread.join()
    assert order == ["first", "second"]
    assert count == 1  # the read-then-write saw the first writer's row: serialised
    eng.dispose()


def test_savepoint_rollback_keeps_outer_work(factory: sessionmaker[Session]) -> None:
    with unit_of_work(factory) as s:
        audit(s, "test", "outer")
        try:
            with s.begin_nested():
                audit(s, "test", "inner")
                s.flush()
                raise RuntimeError("roll back the savepoint only")
        except RuntimeError:
            pass
    with unit_of_work(factory) as s:
        actions = [a.action for a in s.query(AuditEvent).all()]
    assert actions == ["outer"]


def test_audit_log_is_append_only_in_the_database(factory: sessionmaker[Session]) -> None:
    with unit_of_work(factory) as s:
        audit(s, "test", "something", detail=1)
    for statement in ("UPDATE audit_events SET action = 'x'", "DELETE FROM audit_events"):
        with pytest.raises(DBAPIError, match="append-only"), unit_of_work(factory) as s:
            s.execute(text(statement))
    with unit_of_work(factory) as s:
        assert [a.action for a in s.query(AuditEvent).all()] == ["something"]


def test_one_active_session_enforced_by_the_database(factory: sessionmaker[Session]) -> None:
    """Even code that skips the engine's check cannot store two active sessions."""
    pid = _pilot_participant(factory)
    with unit_of_work(factory) as s:
        open_session(s, pid, {"ua": "tab 1"})
    second = ParticipantSession(
        participant_id=pid,
        active_participant_id=pid,
        session_key_sha256="0" * 64,
        client_info={},
    )

    def insert_second() -> None:
        with unit_of_work(factory) as s:
            s.add(second)
            s.flush()

    with pytest.raises(IntegrityError):
        insert_second()
    with unit_of_work(factory) as s:
        assert s.query(ParticipantSession).count() == 1


@pytest.mark.postgres
@pytest.mark.skipif(PG_URL is None, reason="LFD_TEST_POSTGRES_URL is not set")
def test_postgres_durability_check(postgres_url: str) -> None:
    eng = make_engine(postgres_url)  # make_engine runs the check itself; run it explicitly too
    check_postgres_durability(eng)
    eng.dispose()


def test_postgres_durability_check_refuses_fsync_off() -> None:
    """The check reads the server's settings; a server reporting fsync=off is refused."""

    class FakeConn:
        def __enter__(self) -> FakeConn:
            return self

        def __exit__(self, *exc: object) -> None:
            return None

        def execute(self, statement: object) -> FakeResult:
            return FakeResult("off" if "fsync" in str(statement) else "on")

    class FakeResult:
        def __init__(self, value: str) -> None:
            self.value = value

        def scalar_one(self) -> str:
            return self.value

    class FakeEngine:
        def connect(self) -> FakeConn:
            return FakeConn()

    with pytest.raises(DurabilityError, match="fsync=off"):
        check_postgres_durability(FakeEngine())  # type: ignore[arg-type]
