"""The self-enrolling link over HTTP: what it hands out, and what it never does (reach or
name other participants); its cap and its rate limit; the payment CSV is the only way
panel ids leave, and only for a logged-in experimenter."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from api.test_admin_security import PASSWORD, fast_hasher, login  # noqa: F401
from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import Participant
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
        # The participant's own routes: consent and its printable copy, the device check,
        # the beacon's text/plain log, self-withdrawal with the code typed.
        assert a.get("/api/participant/consent-copy").status_code == 404
        ok = a.post(
            "/api/participant/consent", json={"phase_index": 0, "version": "r1", "agree": True}
        )
        assert ok.status_code == 200
        copy = a.get("/api/participant/consent-copy")
        assert copy.status_code == 200
        assert "Remote consent text, version r1." in copy.text
        assert "P001" in copy.text
        check = a.post(
            "/api/participant/device-check",
            json={"width": 300, "height": 900, "rtt_ms": 20.0, "canvas_ok": True,
                  "input_device": "keyboard"},
        ).json()  # fmt: skip
        assert check["passed"] is False
        assert "300×900" in check["problems"][0]
        event = {"seq": 0, "event": "hidden", "phase_index": 1, "t": 1.0}
        beacon = json.dumps({"client_id": "page-0001", "events": [event]})
        r = a.post(
            "/api/participant/interactions/beacon",
            content=beacon,
            headers={"Content-Type": "text/plain;charset=UTF-8"},
        )
        assert r.json() == {"stored": 1}
        with unit_of_work(factory) as s:
            a_id = s.scalar(select(Participant.id).where(Participant.code == "P001"))
        log = admin.get(f"/api/admin/participants/{a_id}/interactions")
        assert log.status_code == 200
        assert [e["event"] for e in log.json()["events"]] == ["hidden"]
        wrong = a.post(
            "/api/participant/withdraw", json={"delete_data": False, "confirm_code": "P002"}
        )
        assert wrong.status_code == 422
        out = a.post(
            "/api/participant/withdraw", json={"delete_data": False, "confirm_code": "P001"}
        )
        assert out.status_code == 200
        stopped = out.json()["state"]["task"]
        assert stopped["reason"] == "withdrawn"
        assert stopped["completion"]["code"] == "WITHDRAW7"
        # The dashboard's CSV bundle, the interaction log asked for too: no panel id in it.
        bundle = admin.get(f"/api/admin/studies/{study_id}/exports/csv.zip?interaction_log=true")
        assert bundle.status_code == 200
        with zipfile.ZipFile(io.BytesIO(bundle.content)) as zf:
            names = {n.rsplit("/", 1)[-1] for n in zf.namelist()}
            assert {"interaction_events.csv", "check_results.csv"} <= names
            assert not any(b"pid-a" in zf.read(n) for n in zf.namelist())


def test_an_anonymous_link_enrols_only_on_start(sqlite_url: str, tmp_path: Path) -> None:
    """A link preview or a prefetch (a GET) enrols nobody; the Start button (a POST) does,
    and the browser that holds the cookie resumes on its next GET."""
    factory = make_session_factory(make_engine(sqlite_url))
    protocol, source = load_protocol(protocol_path("remote.yaml"))
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, source)
        token = recruitment.configure_link(
            s, study.id, is_open=True, cap=None, id_params=[], key_param=None, actor="t"
        ).token
    app = create_app(ApiSettings(database_url=sqlite_url, frontend_dist=tmp_path / "none"))
    with TestClient(app) as client:
        page = client.get(f"/r/{token}", follow_redirects=False)
        assert page.status_code == 200
        assert '<form method="post">' in page.text
        with unit_of_work(factory) as s:
            assert s.scalar(select(func.count(Participant.id))) == 0
        started = client.post(f"/r/{token}", follow_redirects=False)
        assert started.status_code == 303
        assert client.get("/api/participant/state").json()["code"] == "P001"
        assert client.get(f"/r/{token}", follow_redirects=False).status_code == 303
        with unit_of_work(factory) as s:
            assert s.scalar(select(func.count(Participant.id))) == 1


def test_panel_ids_are_redacted_from_access_logs() -> None:
    from lfd_study.api.logging_setup import redact

    line = redact('"GET /r/AbC123?PROLIFIC_PID=5f9e2c&STUDY_ID=s HTTP/1.1" 303')
    assert "5f9e2c" not in line
    assert "AbC123" not in line
    assert line == '"GET /r/… HTTP/1.1" 303'
