"""`make run`'s demo seeding: idempotent, links kept private, a working experimenter login."""

from __future__ import annotations

import stat
from pathlib import Path

from lfd_study.api.admin import auth
from lfd_study.api.demo import DEMO_EXPERIMENTER, seed_demo
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.db.migrate import upgrade

PILOT = Path(__file__).resolve().parents[2] / "study_protocols" / "pilot.yaml"


def test_seed_demo_is_idempotent_and_creates_a_demo_experimenter(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'demo.sqlite3'}"
    upgrade(url)
    engine = make_engine(url)
    factory = make_session_factory(engine)
    links_file = tmp_path / "data" / "demo-links.json"
    try:
        first = seed_demo(factory, PILOT, links_file, n=2)
        again = seed_demo(factory, PILOT, links_file, n=2)

        assert first.created
        assert not again.created
        assert again.study_id == first.study_id
        assert again.links == first.links
        assert len(first.links) == 2
        assert first.experimenter is not None
        assert first.experimenter[0] == DEMO_EXPERIMENTER
        assert again.experimenter == first.experimenter
        assert stat.S_IMODE(links_file.stat().st_mode) == 0o600

        username, password = first.experimenter
        with unit_of_work(factory) as s:
            good = auth.login(
                s, username, password, limiter=auth.ClientLimiter(), client="127.0.0.1"
            )
            bad = auth.login(
                s, username, password + "x", limiter=auth.ClientLimiter(), client="127.0.0.1"
            )
        assert good is not None
        assert bad is None
    finally:
        engine.dispose()
