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


def test_0400_moves_readable_weights_files_into_the_database(tmp_path: Path) -> None:
    """Policies trained before weights were content-addressed: a file this host can read
    (and whose content matches the row's hash) moves into `policy_weights`; one elsewhere
    keeps its path; a downgrade puts the bytes back into `weights_blob`."""
    import hashlib

    url = f"sqlite:///{tmp_path / 'w.sqlite3'}"
    migrate.upgrade(url, "0300")
    here = tmp_path / "here.policy"
    here.write_bytes(b"weights on this host")
    sha = hashlib.sha256(here.read_bytes()).hexdigest()
    eng = create_engine(url)
    insert = text(
        "INSERT INTO policies (id, participant_id, condition, iteration, n_demos, "
        "dataset_sha256, trajectory_ids, preset, weights_path, weights_sha256, "
        "training_metrics, code_version, created_at) VALUES (:id, :id, 'hc', 0, 2, 'd', '[]', "
        "'fast', :path, :sha, '{}', 'v', '2026-01-01')"
    )
    from sqlalchemy.orm import Session

    from lfd_study.db.models import Participant, Study

    with Session(eng) as orm, orm.begin():  # these two tables are the same at 0300
        study = Study(
            name="s", protocol_name="p", protocol_version="1", protocol_snapshot={},
            protocol_sha256="h", protocol_source="", seed=0,
        )  # fmt: skip
        orm.add(study)
        orm.flush()
        for pid in (1, 2):
            orm.add(
                Participant(id=pid, study_id=study.id, code=f"P{pid}", enrol_seq=pid,
                            token_sha256=f"t{pid}")
            )  # fmt: skip
    with eng.begin() as conn:
        conn.execute(insert, {"id": 1, "path": str(here), "sha": sha})
        conn.execute(insert, {"id": 2, "path": "/elsewhere/x.policy", "sha": "e" * 64})
    migrate.upgrade(url)
    with eng.connect() as conn:
        paths = dict(conn.execute(text("SELECT id, weights_path FROM policies")).all())
        stored = conn.execute(text("SELECT sha256, data FROM policy_weights")).all()
    assert paths == {1: None, 2: "/elsewhere/x.policy"}
    assert [(s, bytes(d)) for s, d in stored] == [(sha, b"weights on this host")]
    migrate.downgrade(url, "0300")
    with eng.connect() as conn:
        blob = conn.execute(text("SELECT weights_blob FROM policies WHERE id = 1")).scalar()
    assert bytes(blob) == b"weights on this host"
    eng.dispose()
