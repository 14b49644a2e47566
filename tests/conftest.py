"""Shared database fixtures: every store test runs on SQLite, and on PostgreSQL too when
``LFD_TEST_POSTGRES_URL`` is set (``.ci/run`` sets it).

Schemas are built by running the Alembic migrations, never ``create_all``, so the tests
exercise what production runs. SQLite: the migrated template file is copied per test with
the backup API. PostgreSQL: one fresh schema per test session (``search_path`` carried in
the URL, so subprocesses and Alembic land in it too), tables truncated before each test.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import Engine, create_engine, inspect, text
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db import make_engine, make_session_factory, migrate, unit_of_work
from lfd_study.db.models import AuditEvent

PG_URL = os.environ.get("LFD_TEST_POSTGRES_URL")
REPO_ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = REPO_ROOT / "study_protocols"

BACKENDS = [
    "sqlite",
    pytest.param(
        "postgresql",
        marks=[
            pytest.mark.postgres,
            pytest.mark.skipif(PG_URL is None, reason="LFD_TEST_POSTGRES_URL is not set"),
        ],
    ),
]


def pg_schema_url(base: str, schema: str) -> str:
    sep = "&" if "?" in base else "?"
    return f"{base}{sep}options=-csearch_path%3D{schema}"


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("template") / "template.sqlite3"
    migrate.upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    if PG_URL is None:  # pragma: no cover - the param is skipped before this runs
        pytest.skip("LFD_TEST_POSTGRES_URL is not set")
    schema = f"lfd_test_{uuid.uuid4().hex[:10]}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = pg_schema_url(PG_URL, schema)
    try:
        migrate.upgrade(url)
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def _copy_sqlite(src: Path, dst: Path) -> None:
    with sqlite3.connect(src) as source, sqlite3.connect(dst) as target:
        source.backup(target)
    source.close()
    target.close()


@pytest.fixture
def sqlite_url(sqlite_template: Path, tmp_path: Path) -> str:
    """A migrated, empty SQLite store of this test's own (a copy of the session template)."""
    path = tmp_path / "study.sqlite3"
    _copy_sqlite(sqlite_template, path)
    return f"sqlite:///{path}"


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A migrated, empty database of each backend."""
    if request.param == "sqlite":
        sqlite: str = request.getfixturevalue("sqlite_url")
        return sqlite
    url: str = request.getfixturevalue("postgres_url")
    eng = create_engine(url)
    with eng.begin() as conn:
        names = [n for n in inspect(conn).get_table_names() if n != "alembic_version"]
        tables = ", ".join(f'"{t}"' for t in names)
        conn.execute(text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    eng.dispose()
    return url


@pytest.fixture
def db_engine(db_url: str) -> Iterator[Engine]:
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture
def factory(db_engine: Engine) -> sessionmaker[Session]:
    return make_session_factory(db_engine)


@pytest.fixture
def policy_dir(tmp_path: Path) -> Path:
    path = tmp_path / "policies"
    path.mkdir()
    return path


@contextlib.contextmanager
def holding_write_lock(factory: sessionmaker[Session]) -> Iterator[None]:
    """Another thread's open write transaction for the block: it has flushed one audit event
    (so on SQLite it holds the write lock, and the row is not committed), and it commits
    when the block ends."""
    held, release = threading.Event(), threading.Event()

    def writer() -> None:
        with unit_of_work(factory) as s:
            s.add(AuditEvent(actor="test", action="holding the write lock", details={}))
            s.flush()
            held.set()
            release.wait(30)

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        assert held.wait(30)
        yield
    finally:
        release.set()
        thread.join()


#: Idle pooled connections are dropped before uvicorn closes them (its keep-alive timeout is
#: 5 s): a request sent on a connection the server is closing at that moment fails with
#: "Server disconnected without sending a response". A browser retries such a request; a
#: test's client must not meet the race at all.
CLIENT_KEEPALIVE_S = 2.0


def http_client(base_url: str, timeout: float = 30.0) -> httpx.Client:
    """An HTTP client for a live test server (see `CLIENT_KEEPALIVE_S`)."""
    return httpx.Client(
        base_url=base_url,
        timeout=timeout,
        limits=httpx.Limits(keepalive_expiry=CLIENT_KEEPALIVE_S),
    )
