"""An export reads a snapshot: writers go on while it is open, and it does not see them."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import func, select, text
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS

from lfd_study.analysis.export import export_study
from lfd_study.analysis.export_snapshot import store_snapshot
from lfd_study.db import models as m
from lfd_study.db import unit_of_work
from lfd_study.study import enrolment
from lfd_study.study.protocol import load_protocol


def _study(factory: sessionmaker[Session]) -> int:
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    with unit_of_work(factory) as s:
        study = enrolment.create_study(s, protocol, source)
        enrolment.enrol(s, study.id, 2)
        return study.id


def test_a_write_commits_while_a_snapshot_is_open_and_the_snapshot_does_not_see_it(
    factory: sessionmaker[Session],
) -> None:
    study_id = _study(factory)
    with store_snapshot(factory) as snapshot:
        before = snapshot.session.scalar(select(func.count()).select_from(m.Participant))
        with unit_of_work(factory) as s:
            if s.get_bind().dialect.name == "sqlite":
                s.execute(text("PRAGMA busy_timeout = 100"))  # a held lock fails fast
            enrolment.enrol(s, study_id, 1)  # BEGIN IMMEDIATE on SQLite: the write lock
        after = snapshot.session.scalar(select(func.count()).select_from(m.Participant))
        assert after == before == 2
    with factory() as s:
        assert s.scalar(select(func.count()).select_from(m.Participant)) == 3


def test_a_snapshot_cannot_write_and_an_export_still_completes(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    study_id = _study(factory)
    with (
        store_snapshot(factory) as snapshot,
        pytest.raises(DBAPIError, match=r"(?i)read"),  # SQLite query_only, PostgreSQL READ ONLY
    ):
        snapshot.session.execute(text("DELETE FROM audit_events"))
    written = {p.name for p in export_study(factory, study_id, tmp_path / "out")}
    assert {"participants.csv", "datapackage.json", "study.sqlite3"} <= written
