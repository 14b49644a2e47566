"""Read an export from a snapshot, so that a running study never waits for it.

The store's sessions begin every SQLite transaction ``IMMEDIATE`` (they must, to write
safely), so an export through them held the write lock for its whole run and every
participant's step commit queued behind it. Here an export reads one consistent snapshot
instead, and takes no write lock at all:

- SQLite: the backup API copies the store (one step, under a WAL read transaction, which
  writers do not wait for) into a private file beside the export; the export then reads
  that copy, and the copy itself — scrubbed down to the study and its secrets removed —
  becomes ``study.sqlite3``. One read of the live store, one instant for every file.
- PostgreSQL: one ``REPEATABLE READ READ ONLY`` transaction; the SQLite copy is rebuilt
  from the same snapshot's rows.
"""

from __future__ import annotations

import contextlib
import shutil
import sqlite3
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import DateTime, Engine, TypeDecorator, create_engine
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.analysis.atomic import atomic_path
from lfd_study.analysis.data_dictionary import private_columns
from lfd_study.db.models import Base


@dataclass
class Snapshot:
    """A read-only session on one instant of the store; `sqlite_file` when it is a copy."""

    session: Session
    sqlite_file: Path | None


@contextlib.contextmanager
def store_snapshot(factory: sessionmaker[Session], workdir: Path) -> Iterator[Snapshot]:
    """A :class:`Snapshot` of the store behind `factory`; private files go in `workdir`."""
    bind = factory.kw["bind"]
    engine: Engine = bind.engine
    url = engine.url
    if url.get_backend_name() == "sqlite" and url.database:
        copy = Path(tempfile.mkdtemp(prefix=".snapshot-", dir=workdir)) / "store.sqlite3"
        _backup(Path(url.database), copy)
        reader = create_engine(f"sqlite:///{copy}")
        session = Session(bind=reader)
        try:
            yield Snapshot(session, copy)
        finally:
            session.close()
            reader.dispose()
            shutil.rmtree(copy.parent, ignore_errors=True)
        return
    with factory() as session:
        session.connection(
            execution_options={"isolation_level": "REPEATABLE READ", "postgresql_readonly": True}
        )
        try:
            yield Snapshot(session, None)
        finally:
            session.rollback()


def _backup(source: Path, dest: Path) -> None:
    """Copy the live store with SQLite's backup API in one step (a plain WAL reader)."""
    src = sqlite3.connect(source)
    dst = sqlite3.connect(dest)
    try:
        src.backup(dst)  # pages=-1: all at once, so concurrent writers cannot restart it
        dst.execute("PRAGMA journal_mode = DELETE")
    finally:
        dst.close()
        src.close()


def write_sqlite_copy(
    snapshot: Snapshot, tables: dict[str, Any], study_id: int, dest: Path, rows: Any
) -> None:
    """Write ``study.sqlite3``: the snapshot reduced to `study_id`, secrets removed.

    `tables` maps the exported table names to their models; `rows(name)` yields the model
    instances of one table (used when the snapshot is not already a SQLite file).
    """
    with atomic_path(dest) as tmp:
        if snapshot.sqlite_file is not None:
            snapshot.session.close()
            shutil.copyfile(snapshot.sqlite_file, tmp)
        else:
            _rebuild(tables, rows, Path(tmp))
        conn = sqlite3.connect(tmp)
        try:
            _scrub(conn, tables, study_id)
        finally:
            conn.close()


def _rebuild(tables: dict[str, Any], rows: Any, dest: Path) -> None:
    target = create_engine(f"sqlite:///{dest}")
    try:
        Base.metadata.create_all(target, tables=[m.__table__ for m in tables.values()])
        with target.begin() as conn:
            for name, model in tables.items():
                columns = [c.name for c in model.__table__.columns]
                batch: list[dict[str, Any]] = []
                for obj in rows(name):
                    batch.append({c: getattr(obj, c) for c in columns})
                    if len(batch) >= 2000:
                        conn.execute(model.__table__.insert(), batch)
                        batch = []
                if batch:
                    conn.execute(model.__table__.insert(), batch)
    finally:
        target.dispose()


def _is_timestamp(column: Any) -> bool:
    kind = column.type
    return isinstance(kind, DateTime) or (
        isinstance(kind, TypeDecorator) and isinstance(kind.impl_instance, DateTime)
    )


def _scrub(conn: sqlite3.Connection, tables: dict[str, Any], study_id: int) -> None:
    """Reduce a copy to one study: other studies' rows, unknown tables (the dashboard's
    accounts, anything newer than the dictionary) and private columns go; timestamps get
    their UTC offset written out, as the CSVs carry it."""
    s = int(study_id)
    conn.execute("PRAGMA foreign_keys = OFF")
    for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'").fetchall():
        conn.execute(f'DROP TRIGGER "{name}"')
    known = set(tables) | {"alembic_version"}
    for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall():
        if name not in known and not name.startswith("sqlite_"):
            conn.execute(f'DROP TABLE "{name}"')
    people = f"(SELECT id FROM participants WHERE study_id = {s})"
    owned = [
        n for n, m in tables.items() if "participant_id" in m.__table__.columns and n != "jobs"
    ]
    owned = [n for n in owned if n != "audit_events"]
    statements = [
        f"DELETE FROM studies WHERE id != {s}",
        f"DELETE FROM participants WHERE study_id != {s}",
        *[f"DELETE FROM {t} WHERE participant_id NOT IN {people}" for t in owned],
        "DELETE FROM steps WHERE trajectory_id NOT IN (SELECT id FROM trajectories)",
        "DELETE FROM labels WHERE trajectory_id NOT IN (SELECT id FROM trajectories)",
        "DELETE FROM evaluations WHERE policy_id NOT IN (SELECT id FROM policies)",
        f"DELETE FROM jobs WHERE participant_id IS NULL OR participant_id NOT IN {people}",
        f"DELETE FROM audit_events WHERE study_id IS NULL OR study_id != {s}",
    ]
    for statement in statements:
        conn.execute(statement)
    for name, model in tables.items():
        columns = model.__table__.columns
        for col in sorted(private_columns(name, model)):
            _remove_column(conn, name, columns[col])
        for col in columns:
            if _is_timestamp(col):
                conn.execute(
                    f'UPDATE "{name}" SET "{col.name}" = "{col.name}" || \'+00:00\' '
                    f'WHERE "{col.name}" IS NOT NULL AND "{col.name}" NOT LIKE \'%+00:00\''
                )
    conn.commit()
    conn.execute("VACUUM")


def _remove_column(conn: sqlite3.Connection, table: str, column: Any) -> None:
    """Drop a private column; one SQLite cannot drop (unique, indexed) is overwritten."""
    try:
        conn.execute(f'ALTER TABLE "{table}" DROP COLUMN "{column.name}"')
        return
    except sqlite3.OperationalError:
        pass
    if column.nullable:
        value = "NULL"
    elif column.type.__class__.__name__ == "JSON":
        value = "'{}'"
    else:
        value = "'redacted-' || id"
    conn.execute(f'UPDATE "{table}" SET "{column.name}" = {value}')
