"""Read an export from a snapshot, so that a running study never waits for it.

The store's sessions begin every SQLite transaction ``IMMEDIATE`` (they must, to write
safely), so an export through them held the write lock for its whole run and every
participant's step commit queued behind it. Here an export reads one consistent snapshot
and takes no write lock at all:

- SQLite: one deferred read transaction on its own connection (``query_only``). Under WAL
  a reader sees the database as of its first read and writers never wait for it; nothing
  is copied, so the export adds no burst of disk writes to the live store's fsyncs.
- PostgreSQL: one ``REPEATABLE READ READ ONLY`` transaction.

The SQLite copy in the bundle is built from the same snapshot's rows of the one study
(never a copy of the whole store, so no other study's pages, free or not, can leak), with
private columns dropped or blanked and timestamps carrying their UTC offset.
Large files are written paced (`PACE_BYTES`): flushed to disk every few MiB rather than in
one burst at the end. On ext4 one process's fsync waits for every file's dirty data in the
same journal commit, so a 40 MB export flushed at once stalls every participant's commit.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import enum
import json
import os
import sqlite3
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool

from lfd_study.analysis.atomic import atomic_path
from lfd_study.analysis.data_dictionary import private_columns
from lfd_study.db.models import Base

#: Bytes an export writes between two flushes to disk.
PACE_BYTES = 2 << 20
BATCH_ROWS = 1000


@dataclass
class Snapshot:
    """A read-only session on one instant of the store."""

    session: Session


def _sqlite_reader(database: str) -> Engine:
    """An engine whose transactions are plain (deferred) reads, refused any write."""
    engine = create_engine(
        f"sqlite:///{database}", poolclass=NullPool, connect_args={"timeout": 15}
    )

    @event.listens_for(engine, "connect")
    def on_connect(dbapi_connection: Any, record: Any) -> None:
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves
        dbapi_connection.execute("PRAGMA query_only = ON")

    @event.listens_for(engine, "begin")
    def on_begin(conn: Any) -> None:
        conn.exec_driver_sql("BEGIN")

    return engine


@contextlib.contextmanager
def store_snapshot(factory: sessionmaker[Session]) -> Iterator[Snapshot]:
    """A :class:`Snapshot` of the store behind `factory`, open for the block's duration."""
    engine: Engine = factory.kw["bind"].engine
    url = engine.url
    if url.get_backend_name() == "sqlite" and url.database:
        reader = _sqlite_reader(url.database)
        session = Session(bind=reader)
        try:
            session.execute(text("SELECT count(*) FROM studies"))  # the snapshot starts here
            yield Snapshot(session)
        finally:
            session.rollback()
            session.close()
            reader.dispose()
        return
    with factory() as session:
        session.connection(
            execution_options={"isolation_level": "REPEATABLE READ", "postgresql_readonly": True}
        )
        try:
            yield Snapshot(session)
        finally:
            session.rollback()


class PacedFile:
    """Wraps a file being written: flushes it to disk every `PACE_BYTES` written."""

    def __init__(self, fh: IO[Any]) -> None:
        self._fh = fh
        self._pending = 0

    def write(self, data: Any) -> int:
        n: int = self._fh.write(data)
        self._pending += len(data)
        if self._pending >= PACE_BYTES:
            self.sync()
        return n

    def sync(self) -> None:
        self._fh.flush()
        os.fdatasync(self._fh.fileno())
        self._pending = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)


def write_sqlite_copy(
    tables: dict[str, Any], dest: Path, rows: Callable[[str], Iterable[Any]]
) -> None:
    """Write ``study.sqlite3`` from `rows(name)` (one study's model instances per table)."""
    with atomic_path(dest) as tmp:
        schema = create_engine(f"sqlite:///{tmp}", poolclass=NullPool)
        try:
            Base.metadata.create_all(schema, tables=[m.__table__ for m in tables.values()])
        finally:
            schema.dispose()
        conn = sqlite3.connect(tmp)
        try:
            for name, model in tables.items():
                _copy_rows(conn, name, model, rows(name))
            _drop_private(conn, tables)
        finally:
            conn.close()


def _sqlite_value(value: Any) -> Any:
    """A stored value as the copy keeps it: timestamps ISO 8601 with their UTC offset."""
    if isinstance(value, dt.datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC).isoformat(sep=" ")
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    if isinstance(value, bool):
        return int(value)
    return value


def _private_value(column: Any, row_id: Any) -> Any:
    if column.nullable:
        return None
    if column.type.__class__.__name__ == "JSON":
        return "{}"
    return f"redacted-{row_id}"


def _copy_rows(conn: sqlite3.Connection, name: str, model: Any, objs: Iterable[Any]) -> None:
    """Insert in batches, each committed and flushed to disk (paced, see the module)."""
    columns = list(model.__table__.columns)
    hidden = private_columns(name, model)
    names = ", ".join(f'"{c.name}"' for c in columns)
    marks = ", ".join("?" for _ in columns)
    sql = f'INSERT INTO "{name}" ({names}) VALUES ({marks})'
    batch: list[tuple[Any, ...]] = []
    path = conn.execute("PRAGMA database_list").fetchone()[2]

    def flush() -> None:
        conn.executemany(sql, batch)
        conn.commit()
        with open(path, "rb+") as fh:
            os.fdatasync(fh.fileno())
        batch.clear()

    for obj in objs:
        row_id = getattr(obj, "id", None)
        batch.append(
            tuple(
                _private_value(c, row_id)
                if c.name in hidden
                else _sqlite_value(getattr(obj, c.name))
                for c in columns
            )
        )
        if len(batch) >= BATCH_ROWS:
            flush()
    if batch:
        flush()


def _drop_private(conn: sqlite3.Connection, tables: dict[str, Any]) -> None:
    """Drop the private columns SQLite can drop; unique ones stay, blanked at insert."""
    for name, model in tables.items():
        for col in sorted(private_columns(name, model)):
            with contextlib.suppress(sqlite3.OperationalError):
                conn.execute(f'ALTER TABLE "{name}" DROP COLUMN "{col}"')
    conn.commit()
