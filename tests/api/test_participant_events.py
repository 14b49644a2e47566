"""`/api/participant/events`: the experimenter's pause and resume as server-sent events,
in the socket's own `StatusMessage` words; refused plainly (401, never a 5xx) without a
valid participant link."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx

from api.bots import state
from api.live import LiveServer
from lfd_study.api.ws.step_store import participant_id_for_token
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import ParticipantStatus
from lfd_study.study.enrolment import set_participant_status


def _events(lines: Iterator[str], n: int) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    for line in lines:
        if line.startswith("data: "):
            out.append(json.loads(line.removeprefix("data: ")))
            if len(out) == n:
                break
    return out


def test_pause_and_resume_are_pushed_as_events(server: LiveServer) -> None:
    token = server.tokens[0]
    c = server.client(token)
    assert state(c)["task"]["kind"] == "consent"
    pid = participant_id_for_token(server.factory, token)
    with c.stream("GET", "/api/participant/events", timeout=30) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        assert r.headers["cache-control"] == "no-store"
        lines = r.iter_lines()
        assert next(lines) == "retry: 500"
        first = _events(lines, 1)
        assert first == [{"op": "status", "status": "active", "message": "The study goes on."}]
        with unit_of_work(server.factory) as s:
            set_participant_status(s, pid, ParticipantStatus.PAUSED, reason="t", actor="admin:t")
        (paused,) = _events(lines, 1)
        assert paused["status"] == "paused"
        assert "paused the study" in str(paused["message"])
        with unit_of_work(server.factory) as s:
            set_participant_status(s, pid, ParticipantStatus.ACTIVE, reason="t", actor="admin:t")
        assert _events(lines, 1)[0]["status"] == "active"


def test_events_need_a_participant_link(server: LiveServer) -> None:
    anonymous = httpx.get(f"{server.base_url}/api/participant/events", timeout=10)
    assert anonymous.status_code == 401
    forged = httpx.get(
        f"{server.base_url}/api/participant/events",
        cookies={"lfd_participant": "not-a-token"},
        timeout=10,
    )
    assert forged.status_code == 401
    assert forged.json()["code"] == "unauthenticated"
