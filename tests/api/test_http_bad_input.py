"""Bad HTTP input gets a clear 4xx (never a 500) and leaves the store unchanged."""

from __future__ import annotations

import json
from typing import Any

from api.bots import state
from api.live import LiveServer
from api.test_ws_bad_input import snapshot


def to_label(server: LiveServer, token: str) -> tuple[Any, dict[str, Any]]:
    """Walk to the practice labelling phase with the bot and return the rollout."""
    from api.bots import drive, open_socket, start, to_teleop

    c = to_teleop(server, token)
    with open_socket(server.ws_url, token) as ws:
        drive(ws, start(ws))
    s = state(c)
    assert s["task"]["kind"] == "label", s
    rollout = c.get("/api/participant/rollout").json()
    return c, rollout


def label_url(rollout: dict[str, Any], t: int = 0) -> str:
    return f"/api/participant/rollouts/{rollout['trajectory_id']}/labels/{t}"


GOOD = {"rotation": 0.25, "extension": -0.5, "revision": 1}

RAW_BODIES: list[tuple[str, bytes, int]] = [
    ("malformed_json", b'{"rotation": 0.1,', 422),
    ("nan", b'{"rotation": NaN, "extension": 0, "revision": 1}', 422),
    ("infinity", b'{"rotation": Infinity, "extension": 0, "revision": 1}', 422),
    ("huge_number", b'{"rotation": 1e308, "extension": 0, "revision": 1}', 422),
    ("out_of_bounds", b'{"rotation": 1.5, "extension": 0, "revision": 1}', 422),
    ("wrong_type", b'{"rotation": "0.1", "extension": 0, "revision": 1}', 422),
    ("bool_as_number", b'{"rotation": true, "extension": 0, "revision": 1}', 422),
    ("huge_revision", b'{"rotation": 0, "extension": 0, "revision": 100000000000000000000}', 422),
    ("not_an_object", b"[1, 2, 3]", 422),
    ("extra_field", b'{"rotation": 0, "extension": 0, "revision": 1, "participant_id": 2}', 422),
    ("missing_field", b'{"rotation": 0}', 422),
]


def test_bad_label_bodies(server: LiveServer) -> None:
    c, rollout = to_label(server, server.tokens[0])
    before = snapshot(server)
    for name, body, status in RAW_BODIES:
        r = c.put(label_url(rollout), content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == status, (name, r.text)
        assert r.json()["detail"], name
    assert snapshot(server) == before


def test_label_edge_cases_and_replays(server: LiveServer) -> None:
    c, rollout = to_label(server, server.tokens[0])
    assert c.put(label_url(rollout), json=GOOD).json()["duplicate"] is False
    before = snapshot(server)
    # The same label resent is a duplicate; the same revision with another value a conflict.
    again = c.put(label_url(rollout), json=GOOD)
    assert again.status_code == 200
    assert again.json()["duplicate"] is True
    clash = c.put(label_url(rollout), json={**GOOD, "rotation": -0.9})
    assert clash.status_code == 409, clash.text
    skipped = c.put(label_url(rollout), json={**GOOD, "revision": 5})
    assert skipped.status_code == 409, skipped.text
    # A step past the end, a huge step index, a trajectory that is not this participant's.
    assert c.put(label_url(rollout, len(rollout["frames"]) + 3), json=GOOD).status_code == 404
    assert c.put(label_url(rollout, 10**30), json=GOOD).status_code == 422
    other = server.client(server.tokens[1])
    assert other.put(label_url(rollout), json=GOOD).status_code == 404
    assert (
        other.post(f"/api/participant/rollouts/{rollout['trajectory_id']}/finish").status_code
        == 404
    )
    assert c.post("/api/participant/rollouts/99999/finish").status_code == 404
    # Finishing before the labelling rule is met.
    early = c.post(f"/api/participant/rollouts/{rollout['trajectory_id']}/finish")
    assert early.status_code == 409, early.text
    assert snapshot(server) == before
    # An edit is a new revision; the first version stays in the history.
    edit = c.put(label_url(rollout), json={**GOOD, "rotation": -0.9, "revision": 2})
    assert edit.status_code == 200
    assert edit.json()["revision"] == 2
    assert len(snapshot(server)[2]) == len(before[2]) + 1


def test_requests_without_a_valid_cookie(server: LiveServer) -> None:
    anon = server.client()
    for method, path, body in [
        ("GET", "/api/participant/state", None),
        ("POST", "/api/participant/advance", {"phase_index": 0}),
        ("GET", "/api/participant/rollout", None),
        ("PUT", "/api/participant/rollouts/1/labels/0", GOOD),
    ]:
        r = anon.request(method, path, json=body)
        assert r.status_code == 401, (path, r.text)
    anon.cookies.set("lfd_participant", "forged" * 10)
    assert anon.get("/api/participant/state").status_code == 401
    assert anon.get("/p/" + "x" * 43, follow_redirects=False).status_code == 404


def test_wrong_phase_and_stale_pages(server: LiveServer) -> None:
    c = server.client(server.tokens[0])
    before = snapshot(server)
    # Still in consent: leaving phase 1, answering a questionnaire, labelling are all refused.
    assert c.post("/api/participant/advance", json={"phase_index": 1}).status_code == 409
    assert c.post("/api/participant/advance", json={"phase_index": 0}).status_code == 409
    answers = [{"item_id": "ease", "value": 4}, {"item_id": "labelling_ease", "value": 4}]
    r = c.post("/api/participant/questionnaire", json={"phase_index": 8, "answers": answers})
    assert r.status_code == 409, r.text
    assert c.get("/api/participant/rollout").status_code == 409
    assert c.get("/api/participant/watch").status_code == 409
    bad_consent = c.post(
        "/api/participant/consent", json={"phase_index": 0, "version": "other", "agree": True}
    )
    assert bad_consent.status_code == 422
    refused = c.post(
        "/api/participant/consent", json={"phase_index": 0, "version": "pilot-1", "agree": False}
    )
    assert refused.status_code == 422
    assert snapshot(server) == before
    assert state(c)["task"]["kind"] == "consent"


def test_oversize_bodies_are_refused(server: LiveServer) -> None:
    c = server.client(server.tokens[0])
    before = snapshot(server)
    # Within the route's bound but over the schema's: a 422 that names the limit.
    long = json.dumps({"phase_index": 0, "answers": [{"item_id": "x", "text": "y" * 100_000}]})
    r = c.post(
        "/api/participant/questionnaire", content=long, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422
    assert "20000" in r.text
    # Over the route's bound: 413 before anything is parsed.
    big = json.dumps({"phase_index": 0, "answers": [{"item_id": "x", "text": "y" * 3_000_000}]})
    r = c.post(
        "/api/participant/questionnaire", content=big, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 413
    assert snapshot(server) == before


def test_questionnaire_validation(server: LiveServer) -> None:
    c = server.client(server.tokens[0])
    before = snapshot(server)
    # JSON has no NaN; browsers' JSON.stringify writes null, Python's json writes the literal.
    raw = b'{"phase_index": 0, "answers": [{"item_id": "ease", "value": NaN}]}'
    r = c.post(
        "/api/participant/questionnaire", content=raw, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422
    dup = (
        b'{"phase_index": 0, "answers": [{"item_id": "ease", "value": 1},'
        b' {"item_id": "ease", "value": 2}]}'
    )
    r = c.post(
        "/api/participant/questionnaire", content=dup, headers={"Content-Type": "application/json"}
    )
    assert r.status_code in (409, 422)
    assert snapshot(server) == before


def test_a_label_is_committed_before_it_is_acknowledged(server: LiveServer) -> None:
    """The request's commit runs before the response is sent (FastAPI's default would not).

    The race is rare on a fast disk, so the configuration itself is checked as well.
    """
    from typing import get_args

    from sqlalchemy import select

    from lfd_study.api.deps import SessionDep

    assert get_args(SessionDep)[1].scope == "function"

    from lfd_study.db.engine import unit_of_work
    from lfd_study.db.models import Label

    c, rollout = to_label(server, server.tokens[0])
    for t in range(min(20, len(rollout["frames"]) - 1)):
        ack = c.put(label_url(rollout, t), json=GOOD)
        assert ack.status_code == 200
        with unit_of_work(server.factory) as db:
            stored = db.scalars(
                select(Label.t).where(Label.trajectory_id == rollout["trajectory_id"], Label.t == t)
            ).all()
        assert list(stored) == [t]
