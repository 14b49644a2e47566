"""Migrations build the schema from empty, agree with the models, and downgrade cleanly."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest
from sqlalchemy import create_engine, inspect, text
from tests.conftest import PG_URL, pg_schema_url

from lfd_study.db import migrate
from lfd_study.db.models import ALL_TABLES


def _roundtrip(url: str) -> None:
    migrate.upgrade(url)
    migrate.check(url)  # raises MigrationMismatchError when models and migrations differ
    eng = create_engine(url)
    assert set(ALL_TABLES) <= set(inspect(eng).get_table_names())
    eng.dispose()
    migrate.downgrade(url, "base")
    eng = create_engine(url)
    assert set(inspect(eng).get_table_names()) <= {"alembic_version"}
    eng.dispose()
    migrate.upgrade(url)
    migrate.check(url)


def test_sqlite_upgrade_check_downgrade(tmp_path: Path) -> None:
    _roundtrip(f"sqlite:///{tmp_path / 'm.sqlite3'}")


@pytest.mark.postgres
@pytest.mark.skipif(PG_URL is None, reason="LFD_TEST_POSTGRES_URL is not set")
def test_postgres_upgrade_check_downgrade() -> None:
    assert PG_URL is not None
    schema = f"lfd_mig_{uuid.uuid4().hex[:10]}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        _roundtrip(pg_schema_url(PG_URL, schema))
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def test_check_detects_a_model_the_migrations_lack(tmp_path: Path) -> None:
    """`alembic check` is a real gate: an extra table in the metadata is reported."""
    from sqlalchemy import Column, Integer, Table

    from lfd_study.db.models import Base

    url = f"sqlite:///{tmp_path / 'c.sqlite3'}"
    migrate.upgrade(url)
    extra = Table("not_migrated", Base.metadata, Column("id", Integer, primary_key=True))
    try:
        with pytest.raises(migrate.MigrationMismatchError):
            migrate.check(url)
    finally:
        Base.metadata.remove(extra)
    migrate.check(url)
