"""One vocabulary between the study and the browser: task kinds, limits and error codes.

The study's typed tasks and the participant API's task schemas carry the same kind
names; each questionnaire limit the protocol sets reaches the schema; an HTTP error body
names its error with the same code a WebSocket error message uses.
"""

from __future__ import annotations

import json
import typing

from api.bots import KEYBOARD, open_socket
from api.live import LiveServer
from lfd_study.api.participant import schemas
from lfd_study.api.participant.service import task_out
from lfd_study.study.errors import NotAuthenticated, WrongPhase
from lfd_study.study.protocol import parse_protocol
from lfd_study.study.tasks import TASK_TYPES, QuestionnaireTask, Task

PROTOCOL = """
name: limits
version: "1"
title: Limits
phases:
  - kind: questionnaire
    id: q
    questionnaire: limits
    items:
      - {type: text, id: long_answer, text: Tell us more, max_length: 12345, required: true}
      - {type: text, id: short_answer, text: One word, max_length: 1}
      - {type: likert, id: ease, text: "How easy?", min: 0, max: 10, anchors: [hard, easy]}
      - {type: nasa_tlx}
"""


def _schema_kinds() -> set[str]:
    members = typing.get_args(typing.get_args(schemas.Task)[0])
    return {m.model_fields["kind"].default for m in members}


def test_study_and_api_name_the_same_task_kinds() -> None:
    study_kinds = {cls.kind for cls in TASK_TYPES}
    assert len(study_kinds) == len(TASK_TYPES)
    assert study_kinds == _schema_kinds()
    assert set(typing.get_args(Task)) == set(TASK_TYPES)


def test_every_questionnaire_limit_reaches_the_schema() -> None:
    protocol = parse_protocol(PROTOCOL, "limits.yaml")
    phase = protocol.phase_by_id("q")
    items = tuple(phase.scale_items())  # type: ignore[union-attr]
    task = QuestionnaireTask(
        participant_id=1,
        phase_index=0,
        phase_id="q",
        phase_kind="questionnaire",
        block_id=None,
        title=None,
        questionnaire="limits",
        items=items,
    )
    out = task_out(task)
    assert isinstance(out, schemas.QuestionnaireTask)
    by_id = {i.id: i for i in out.items}
    assert by_id["long_answer"].max_length == 12345
    assert by_id["long_answer"].required
    assert by_id["short_answer"].max_length == 1
    assert not by_id["short_answer"].required
    assert (by_id["ease"].min, by_id["ease"].max, by_id["ease"].step) == (0, 10, 1)
    assert by_id["ease"].anchors == ("hard", "easy")
    assert by_id["tlx_mental"].anchors == ("very low", "very high")
    assert by_id["tlx_performance"].anchors == ("perfect", "failure")
    assert (by_id["tlx_effort"].min, by_id["tlx_effort"].max, by_id["tlx_effort"].step) == (
        0,
        100,
        5,
    )
    for item in items:
        mapped = by_id[item.id]
        assert (mapped.type, mapped.min, mapped.max, mapped.step, mapped.required) == (
            item.type,
            item.min,
            item.max,
            item.step,
            item.required,
        )
        assert (mapped.max_length, mapped.anchors) == (item.max_length, item.anchors)


def test_http_and_websocket_errors_share_their_codes(server: LiveServer) -> None:
    token = server.tokens[0]
    c = server.client(token)
    # The participant is at consent: a demonstration is the wrong phase on both transports.
    r = c.post("/api/participant/advance", json={"phase_index": 3})
    assert r.status_code == 409, r.text
    assert r.json()["code"] == WrongPhase.code == "wrong_phase"
    assert r.json()["error"] == "WrongPhase"
    with open_socket(server.ws_url, token) as ws:
        ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
        message = json.loads(ws.recv(timeout=10))
    assert message["op"] == "error"
    assert message["error"] == WrongPhase.code

    anonymous = server.client()
    r = anonymous.get("/api/participant/state")
    assert r.status_code == 401
    assert r.json()["code"] == NotAuthenticated.code
    with open_socket(server.ws_url, None) as ws:
        message = json.loads(ws.recv(timeout=10))
    assert message["error"] == NotAuthenticated.code
