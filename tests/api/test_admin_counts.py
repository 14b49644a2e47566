"""The dashboard's counts say what they count: answers outside a condition block are
reported as such (not "no answers"), withdrawn participants' answers are not counted."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from api.test_admin_security import AdminEnv, admin_env, fast_hasher, login
from lfd_study.db.models import QuestionnaireAnswer

__all__ = ["admin_env", "fast_hasher"]


@pytest.fixture
def client(admin_env: AdminEnv) -> Iterator[TestClient]:
    with TestClient(admin_env.app) as c:
        c.headers["X-CSRF-Token"] = login(c)
        yield c


def _answer(env: AdminEnv, item: str, block: str | None, value: float | None) -> None:
    with env.factory() as s:
        s.add(
            QuestionnaireAnswer(
                participant_id=env.participant_id,
                phase_index=9,
                phase_id="short_questionnaire",
                questionnaire="pilot",
                block_id=block,
                item_id=item,
                value=value,
                text_value=None if value is not None else "free text",
            )
        )
        s.commit()


def test_answers_outside_blocks_are_counted_not_hidden(
    client: TestClient, admin_env: AdminEnv
) -> None:
    url = f"/api/admin/studies/{admin_env.study_id}/analysis"
    before = client.get(url).json()["result"]
    assert before["questionnaire"] == []
    assert before["questionnaire_outside_blocks"] == {}
    _answer(admin_env, "ease", None, 4.0)
    _answer(admin_env, "labelling_ease", None, 5.0)
    _answer(admin_env, "comment", None, None)  # a text answer is not a numeric one
    result = client.get(url).json()["result"]
    # Outside a block: compared in neither condition, but counted and named.
    assert result["questionnaire"] == []
    assert result["questionnaire_outside_blocks"] == {"pilot": 2}
    # A withdrawn participant's answers leave the count with the participant.
    status = f"/api/admin/participants/{admin_env.participant_id}/status"
    r = client.post(status, json={"status": "withdrawn", "reason": "asked"})
    assert r.status_code == 200
    assert client.get(url).json()["result"]["questionnaire_outside_blocks"] == {}
