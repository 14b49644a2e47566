"""The self-enrolling link over HTTP: what it hands out, and what it never does (reach or
name other participants); its cap and its rate limit; the payment CSV is the only way
panel ids leave, and only for a logged-in experimenter."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from api.test_admin_security import PASSWORD, fast_hasher, login  # noqa: F401
from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.study import recruitment
from lfd_study.study.enrolment import create_study
from lfd_study.study.protocol import load_protocol
from study.helpers import protocol_path


def test_link_enrols_resumes_caps_limits_and_names_nobody(sqlite_url: str, tmp_path: Path) -> None:
    factory = make_session_factory(make_engine(sqlite_url))
    protocol, source = load_protocol(protocol_path("remote.yaml"))
    with unit_of_work(factory) as s:
        auth.create_account(s, "alice", PASSWORD)
        study = create_study(s, protocol, source)
        names, key = recruitment.PANEL_PRESETS["prolific"]
        token = recruitment.configure_link(
            s, study.id, is_open=True, cap=2, id_params=names, key_param=key, actor="t"
        ).token
        study_id = study.id
    settings = ApiSettings(
        database_url=sqlite_url, frontend_dist=tmp_path / "none", recruitment_visits_per_minute=6
    )
    app = create_app(settings)
    with TestClient(app) as a, TestClient(app) as b, TestClient(app) as admin:
        first = a.get(
            f"/r/{token}?PROLIFIC_PID=pid-a&STUDY_ID=s&SESSION_ID=x", follow_redirects=False
        )
        assert first.status_code == 303
        assert first.headers["location"] == "/app/"  # nothing about the participant in the URL
        assert "pid-a" not in first.text
        me = a.get("/api/participant/state").json()
        assert me["code"] == "P001"
        # Another browser, another id: another participant, and a's cookie is not b's.
        b.get(f"/r/{token}?PROLIFIC_PID=pid-b", follow_redirects=False)
        assert b.get("/api/participant/state").json()["code"] == "P002"
        assert a.cookies.get(settings.cookie_name) != b.cookies.get(settings.cookie_name)
        # The same id again, from a fresh browser: the same participant.
        a.cookies.clear()
        again = a.get(f"/r/{token}?PROLIFIC_PID=pid-a", follow_redirects=False)
        assert again.status_code == 303
        assert a.get("/api/participant/state").json()["code"] == "P001"
        # Full: a new id is turned away with a page that names no one.
        full = b.get(f"/r/{token}?PROLIFIC_PID=pid-c", follow_redirects=False)
        assert full.status_code == 410
        assert "all the participants" in full.text
        assert "P00" not in full.text
        assert "pid-" not in full.text
        # A wrong token is an unknown path like any other.
        assert b.get("/r/not-a-token", follow_redirects=False).status_code == 404
        # Six visits a minute per address: the seventh is refused before anything runs.
        assert b.get(f"/r/{token}?PROLIFIC_PID=pid-b", follow_redirects=False).status_code == 303
        limited = b.get(f"/r/{token}?PROLIFIC_PID=pid-b", follow_redirects=False)
        assert limited.status_code == 429
        # The payment CSV: only for the experimenter, only as an explicit POST.
        assert admin.post(f"/api/admin/studies/{study_id}/payments.csv").status_code == 401
        csrf = login(admin)
        csv = admin.post(
            f"/api/admin/studies/{study_id}/payments.csv", headers={"X-CSRF-Token": csrf}
        )
        assert csv.status_code == 200
        lines = csv.text.splitlines()
        assert lines[0] == "PROLIFIC_PID,STUDY_ID,SESSION_ID,participant_code,status,completed_at"
        assert lines[1].startswith("pid-a,s,x,P001,active,")
        panel = admin.get(f"/api/admin/studies/{study_id}/recruitment").json()
        assert panel["full"] is True
        assert [o["n"] for o in panel["by_order"]] == [1, 1]
        assert "pid-a" not in str(panel)
