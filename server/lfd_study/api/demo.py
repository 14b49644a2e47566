"""Seeding the demo study that `lfd-study demo` (and `make run`) serves."""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Study
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol

DEMO_NAME = "Demo (pilot protocol)"
#: The experimenter account `make run` creates so the dashboard can be tried at once.
DEMO_EXPERIMENTER = "demo"


@dataclass(frozen=True)
class DemoStudy:
    study_id: int
    created: bool
    links: list[tuple[str, str]]  # (participant code, path /p/<token>)
    experimenter: tuple[str, str] | None = None  # (username, password) of the demo account


def seed_demo(
    factory: sessionmaker[Session], protocol_path: Path, links_file: Path, n: int = 3
) -> DemoStudy:
    """Create the demo study once; enrol `n` participants the first time.

    Link tokens are shown once and only their hashes are stored, so the demo keeps its
    links in `links_file` (mode 0600, under the ignored data folder) to print them again.
    """
    protocol, source = load_protocol(protocol_path)
    with unit_of_work(factory) as s:
        existing = s.scalars(
            select(Study).where(Study.name == DEMO_NAME, Study.protocol_sha256 == protocol.sha256())
        ).first()
        if existing is not None and links_file.is_file():
            saved = json.loads(links_file.read_text())
            if saved.get("study_id") == existing.id:
                account = saved.get("experimenter")
                return DemoStudy(
                    existing.id,
                    False,
                    [(str(c), str(p)) for c, p in saved["links"]],
                    (str(account[0]), str(account[1])) if account else None,
                )
        created = existing is None
        study = existing or create_study(s, protocol, source, name=DEMO_NAME)
        s.flush()
        enrolled = enrol(s, study.id, n)
        links = [(e.code, f"/p/{e.token}") for e in enrolled]
        study_id = study.id
        experimenter = _demo_experimenter(s)
    links_file.parent.mkdir(parents=True, exist_ok=True)
    tmp = links_file.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump({"study_id": study_id, "links": links, "experimenter": experimenter}, f)
    tmp.replace(links_file)
    return DemoStudy(study_id, created, links, experimenter)


def _demo_experimenter(session: Session) -> tuple[str, str] | None:
    """Create the demo experimenter with a fresh random password, unless it exists.

    Only the argon2 hash is stored; the password is kept in the 0600 links file so that
    later `make run`s can print it again.
    """
    from lfd_study.api.admin import auth, repository

    if repository.account_by_username(session, DEMO_EXPERIMENTER) is not None:
        return None
    password = secrets.token_urlsafe(12)
    auth.create_account(session, DEMO_EXPERIMENTER, password)
    return DEMO_EXPERIMENTER, password
