"""Engines and sessions with the durability settings the study relies on.

SQLite (the default, one file under ``./data``): every connection gets WAL,
``synchronous=FULL`` (a commit survives power loss), ``foreign_keys=ON`` and a busy timeout,
and every transaction begins with ``BEGIN IMMEDIATE``. The last point matters: a deferred
transaction that reads and then writes fails at once with "database is locked" when another
writer got there first, whatever the timeout. pysqlite's own transaction handling is
switched off (``isolation_level = None``) and SQLAlchemy emits the BEGIN itself — the
documented recipe, which also makes SAVEPOINTs work.

The web servers' writer threads also hold the database's writer lock (`db.writer_lock`)
from just before each BEGIN IMMEDIATE until its COMMIT or ROLLBACK has returned, so that
one server's writer waiting for another's is woken the moment it is free, instead of
sleeping in SQLite's busy handler.

PostgreSQL (``LFD_DATABASE_URL``): at start-up we refuse to run when ``fsync`` or
``synchronous_commit`` is off, because then an acknowledged write may not be durable.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.writer_lock import (
    WriterLockConnection,
    this_thread_takes_writer_lock,
    writer_lock_path,
)

DEFAULT_SQLITE_PATH = Path("data") / "lfd_study.sqlite3"
BUSY_TIMEOUT_MS = 15_000


class ReadOnlyWriteError(RuntimeError):
    """A read-only unit of work tried to write (refused before the statement ran)."""


class DurabilityError(RuntimeError):
    """The database is configured so that a committed write might be lost."""


def database_url(url: str | None = None) -> str:
    """The URL to use: the argument, else ``LFD_DATABASE_URL``, else the default SQLite file."""
    if url:
        return url
    env = os.environ.get("LFD_DATABASE_URL")
    if env:
        return env
    return f"sqlite:///{DEFAULT_SQLITE_PATH}"


def _configure_sqlite(engine: Engine, lock_path: str) -> None:
    @event.listens_for(engine, "connect")
    def do_connect(dbapi_connection: Any, connection_record: Any) -> None:
        # Disable pysqlite's own BEGIN handling entirely; we emit BEGIN ourselves below.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA synchronous = FULL")
            cursor.execute("PRAGMA foreign_keys = ON")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def do_begin(conn: Any) -> None:
        # Writers take the lock up front (a deferred transaction that read first cannot
        # wait for it later); a read-only unit of work reads its WAL snapshot beside them.
        read_only = conn.get_execution_options().get(READ_ONLY_OPTION, False)
        if read_only or not this_thread_takes_writer_lock():
            conn.exec_driver_sql("BEGIN" if read_only else "BEGIN IMMEDIATE")
            return
        dbapi_connection = conn.connection.dbapi_connection
        dbapi_connection.hold_writer_lock(lock_path)
        try:
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            dbapi_connection.rollback()  # no transaction to end: it lets the writer lock go
            raise


#: The first words of the statements a read-only unit of work refuses.
_WRITE_VERBS = frozenset({"INSERT", "UPDATE", "DELETE", "REPLACE", "CREATE", "DROP", "ALTER"})


def _refuse_writes_in_read_only(engine: Engine) -> None:
    """A write in a read-only unit of work raises `ReadOnlyWriteError` before it runs.

    Its transaction is always rolled back, so the write would otherwise vanish without a
    word; and on SQLite it would take the write lock through the busy handler, the very
    wait the read-only unit of work exists to avoid. A handler that writes by mistake
    (a change to a loaded row, flushed by the next query) now fails where it is made.
    """

    @event.listens_for(engine, "before_cursor_execute")
    def refuse(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if not conn.get_execution_options().get(READ_ONLY_OPTION, False):
            return
        words = statement.split(None, 1)
        if words and words[0].upper() in _WRITE_VERBS:
            raise ReadOnlyWriteError(f"a read-only unit of work refused: {statement[:80]}")


def check_postgres_durability(engine: Engine) -> None:
    """Raise :class:`DurabilityError` unless fsync and synchronous_commit are on."""
    with engine.connect() as conn:
        fsync = conn.execute(text("SHOW fsync")).scalar_one()
        sync_commit = conn.execute(text("SHOW synchronous_commit")).scalar_one()
    if str(fsync).lower() != "on":
        raise DurabilityError(f"PostgreSQL has fsync={fsync}; acknowledged writes could be lost")
    if str(sync_commit).lower() == "off":
        raise DurabilityError(
            "PostgreSQL has synchronous_commit=off; acknowledged writes could be lost"
        )


#: Each engine's connection pool, the same on both backends (SQLAlchemy's defaults, written
#: out because the web process sizes its request gate from them: `api.deps`).
POOL_SIZE = 5
POOL_MAX_OVERFLOW = 10
POOL_CONNECTIONS = POOL_SIZE + POOL_MAX_OVERFLOW


def make_engine(url: str | None = None, *, check_durability: bool = True) -> Engine:
    """Create the engine for `url` (see :func:`database_url`) with the durability settings."""
    resolved = make_url(database_url(url))
    if resolved.get_backend_name() == "sqlite":
        database = resolved.database
        if not database or database == ":memory:":
            raise ValueError("the study store needs a SQLite file, not an in-memory database")
        Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            resolved,
            connect_args={
                "check_same_thread": False,
                "timeout": BUSY_TIMEOUT_MS / 1000,
                "factory": WriterLockConnection,
            },
            pool_pre_ping=False,
            pool_size=POOL_SIZE,
            max_overflow=POOL_MAX_OVERFLOW,
        )
        _configure_sqlite(engine, writer_lock_path(database))
    else:
        engine = create_engine(
            resolved, pool_pre_ping=True, pool_size=POOL_SIZE, max_overflow=POOL_MAX_OVERFLOW
        )
        if check_durability and resolved.get_backend_name() == "postgresql":
            check_postgres_durability(engine)
    _refuse_writes_in_read_only(engine)
    return engine


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (results are returned to callers)."""
    return sessionmaker(bind=engine, expire_on_commit=False, autoflush=True)


@contextlib.contextmanager
def unit_of_work(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One transaction: commit on success, roll back on any exception.

    Services never commit; this is where the caller's unit of work ends. A write is
    acknowledged only after this block has exited without error.
    """
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


#: The connection execution option `read_only_unit_of_work` sets (see `_configure_sqlite`).
READ_ONLY_OPTION = "lfd_read_only"


@contextlib.contextmanager
def read_only_unit_of_work(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A transaction that only reads, and is always rolled back.

    On SQLite every other unit of work begins IMMEDIATE, taking the database's one write
    lock, so a read from another thread would queue behind the writer thread's commits;
    this one begins deferred and reads its WAL snapshot without the lock. A write in it is
    refused before it runs (`ReadOnlyWriteError`). On PostgreSQL it is a plain
    transaction, rolled back, with the same refusal.
    """
    session = factory()
    try:
        session.connection(execution_options={READ_ONLY_OPTION: True})
        yield session
    finally:
        session.rollback()
        session.close()


def is_sqlite(engine: Engine) -> bool:
    return engine.dialect.name == "sqlite"
