"""The self-enrolling link on both backends: simultaneous first visits, cap, closing,
the quiz's screen-out, completion codes, self-withdrawal and the interaction log."""

from __future__ import annotations

import threading
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.analysis.exclusions import participants_with_reasons
from lfd_study.analysis.export import export_study
from lfd_study.analysis.loader import load_analysis_input
from lfd_study.analysis.report import write_report
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import OrderAssignment, Participant, ParticipantStatus
from lfd_study.db.remote_models import ExternalId
from lfd_study.study import checks, completion, interactions, recruitment
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study
from lfd_study.study.errors import Conflict, InvalidInput, NotFound
from lfd_study.study.protocol import load_protocol
from lfd_study.study.questionnaires import answer_questionnaire
from lfd_study.study.tasks import StoppedTask, get_current_task
from study.helpers import make_study, protocol_path, simulation, synthetic

PROLIFIC = recruitment.PANEL_PRESETS["prolific"]


def _study(factory: sessionmaker[Session], cap: int | None = None) -> tuple[int, str]:
    protocol, source = load_protocol(protocol_path("remote.yaml"))
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, source)
        link = recruitment.configure_link(
            s,
            study.id,
            is_open=True,
            cap=cap,
            id_params=PROLIFIC[0],
            key_param=PROLIFIC[1],
            actor="test",
        )
        return study.id, link.token


def _visit(factory: sessionmaker[Session], token: str, pid: str) -> recruitment.Visit:
    with unit_of_work(factory) as s:
        return recruitment.visit(
            s, token, {"PROLIFIC_PID": pid, "STUDY_ID": "st1", "SESSION_ID": f"se-{pid}"}
        )


def test_fifty_simultaneous_first_visits_of_ten_ids_make_ten_balanced_participants(
    factory: sessionmaker[Session],
) -> None:
    study_id, token = _study(factory)
    pids = [f"pid{i:02d}" for i in range(10)] * 5
    start = threading.Barrier(len(pids))

    def go(pid: str) -> tuple[str, int, str]:
        start.wait()
        v = _visit(factory, token, pid)
        return pid, v.participant_id, v.token

    with ThreadPoolExecutor(len(pids)) as pool:
        results = list(pool.map(go, pids))
    by_pid: dict[str, set[tuple[int, str]]] = {}
    for pid, participant_id, cookie in results:
        by_pid.setdefault(pid, set()).add((participant_id, cookie))
    assert all(len(v) == 1 for v in by_pid.values()), by_pid  # one participant, one token each
    with unit_of_work(factory) as s:
        n = s.scalar(select(func.count(Participant.id)).where(Participant.study_id == study_id))
        orders = Counter(
            s.scalars(
                select(OrderAssignment.order_index)
                .join(Participant)
                .where(Participant.study_id == study_id)
            )
        )
        visits = sorted(s.scalars(select(ExternalId.visits)))
    assert n == 10
    assert orders == {0: 5, 1: 5}
    assert visits == [5] * 10


def test_cap_and_closing_stop_new_participants_but_not_known_ones(
    factory: sessionmaker[Session],
) -> None:
    study_id, token = _study(factory, cap=2)
    a = _visit(factory, token, "aaa")
    _visit(factory, token, "bbb")
    with pytest.raises(Conflict, match="all the participants"):
        _visit(factory, token, "ccc")
    assert _visit(factory, token, "aaa").participant_id == a.participant_id
    with unit_of_work(factory) as s:
        recruitment.configure_link(
            s,
            study_id,
            is_open=False,
            cap=None,
            id_params=PROLIFIC[0],
            key_param=PROLIFIC[1],
            actor="test",
        )
    with pytest.raises(Conflict, match="not taking participants"):
        _visit(factory, token, "ddd")
    assert _visit(factory, token, "aaa").resumed
    with pytest.raises(NotFound):
        _visit(factory, token[:-1] + ("x" if token[-1] != "x" else "y"), "aaa")
    with pytest.raises(InvalidInput, match="PROLIFIC_PID"), unit_of_work(factory) as s:
        recruitment.visit(s, token, {"STUDY_ID": "x"})
    with pytest.raises(InvalidInput, match="not a valid id"):
        _visit(factory, token, "a b<script>")


def _through_consent(factory: sessionmaker[Session], token: str, pid: str) -> int:
    v = _visit(factory, token, pid)
    with unit_of_work(factory) as s:
        give_consent(s, v.participant_id, 0, "r1")
    return v.participant_id


def test_failed_quiz_screens_out_with_its_code_and_a_resend_is_not_a_second_failure(
    factory: sessionmaker[Session],
) -> None:
    _, token = _study(factory)
    pid = _through_consent(factory, token, "quiz@1")
    with unit_of_work(factory) as s:
        first = checks.answer_quiz(s, pid, 1, 0, {"goal": 0})
        again = checks.answer_quiz(s, pid, 1, 0, {"goal": 0})
    assert (first.passed, first.wrong, first.attempts_left) == (False, ("goal",), 1)
    assert again.duplicate
    assert not again.screened_out
    with unit_of_work(factory) as s:
        last = checks.answer_quiz(s, pid, 1, 1, {"goal": 0})
        task = get_current_task(s, pid)
        ending = completion.completion_of(s, pid)
    assert last.screened_out
    assert isinstance(task, StoppedTask)
    assert task.reason == "screened_out"
    assert ending is not None
    assert ending.code == "SCREEN9"
    # The panel id is URL-encoded into the redirect.
    assert ending.redirect_url == "https://panel.example/complete?cc=SCREEN9&pid=quiz%401"
    other = _through_consent(factory, token, "quiz2")
    with unit_of_work(factory) as s:
        assert checks.answer_quiz(s, other, 1, 0, {"goal": 1}).passed
        assert s.get_one(Participant, other).phase_index == 2


def test_self_withdrawal_deletes_on_request_and_gets_the_withdrawal_code(
    factory: sessionmaker[Session],
) -> None:
    _, token = _study(factory)
    pid = _through_consent(factory, token, "leaver")
    with unit_of_work(factory) as s:
        out = completion.withdraw_self(s, pid, delete_data=True, reason="")
        ending = completion.completion_of(s, pid)
        status = s.get_one(Participant, pid).status
    assert out.deleted is not None
    assert out.deleted["consent_records"] == 1
    assert status == ParticipantStatus.WITHDRAWN
    assert ending is not None
    assert ending.code == "WITHDRAW7"
    with unit_of_work(factory) as s, pytest.raises(Conflict):
        completion.withdraw_self(s, pid, delete_data=False, reason="")


def test_interaction_log_is_idempotent_and_refuses_foreign_trajectories(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    study_id, token = _study(factory)
    pid = _through_consent(factory, token, "logger")
    events = [
        interactions.EventIn(0, "hidden", 1, None, 1.0),
        interactions.EventIn(1, "visible", 1, None, 2.0),
    ]
    with unit_of_work(factory) as s:
        assert interactions.record_events(s, pid, "client-abc", events) == 2
        assert interactions.record_events(s, pid, "client-abc", events) == 0
    with unit_of_work(factory) as s, pytest.raises(NotFound):
        interactions.record_events(
            s, pid, "client-abc", [interactions.EventIn(2, "blur", 1, 999_999, 3.0)]
        )
    with unit_of_work(factory) as s, pytest.raises(InvalidInput):
        interactions.record_events(
            s, pid, "client-abc", [interactions.EventIn(3, "blur", 99, None, 3.0)]
        )
    with unit_of_work(factory) as s:
        assert [e.event for e in interactions.events_of(s, pid)] == ["hidden", "visible"]
    # The exports carry the log (when asked) but no panel id.
    files = export_study(factory, study_id, tmp_path, opt_in=("interaction_events",))
    names = {f.name for f in files}
    assert "interaction_events.csv" in names
    for f in files:
        assert b"logger" not in f.read_bytes(), f.name


def test_the_analysis_excludes_by_the_protocols_rules_and_says_why(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    study_id, token = _study(factory)
    # Rows 0, 1, 0 of the balanced design: both answerers meet the questionnaire first.
    careless, _, careful = (
        _through_consent(factory, token, p) for p in ("careless", "drives_first", "careful")
    )
    with unit_of_work(factory) as s:
        for pid, value in ((careless, 5), (careful, 2)):
            checks.answer_quiz(s, pid, 1, 0, {"goal": 1})
            phase = s.get_one(Participant, pid).phase_index
            answer_questionnaire(s, pid, phase, {"care": value})
    leaver = _through_consent(factory, token, "leaver")
    with unit_of_work(factory) as s:
        completion.withdraw_self(s, leaver, delete_data=False, reason="")
        included, excluded = participants_with_reasons(s, study_id)
        codes = {p.id: p.code for p in s.scalars(select(Participant))}
    assert careful in included
    assert careless not in included
    assert excluded == {
        codes[careless]: "1 attention check failed (rule: at most 0)",
        codes[leaver]: "withdrawn",
    }
    with unit_of_work(factory) as s:
        data = load_analysis_input(s, study_id)
    write_report(data, tmp_path / "report")
    page = (tmp_path / "report" / "index.html").read_text()
    assert f"{codes[careless]} (1 attention check failed (rule: at most 0))" in page
    assert f"{codes[leaver]} (withdrawn)" in page


def test_synthetic_participants_pass_the_quiz_and_finish(factory: sessionmaker[Session]) -> None:
    _, enrolments = make_study(factory, n=1, protocol_file="remote.yaml")
    participant = synthetic(enrolments[0])
    sim = simulation(factory, "remote.yaml")
    for _ in range(20):
        if participant.done:
            break
        assert sim.step(participant)
    assert participant.done
    assert participant.phase_id == "done"


def test_another_studys_participant_never_comes_back_through_a_link(
    factory: sessionmaker[Session],
) -> None:
    """The same panel id on study B's link is another participant, and a browser holding
    study A's cookie gets a new participant from an anonymous link of study C."""
    _, token_a = _study(factory)
    _, token_b = _study(factory)
    a = _visit(factory, token_a, "same-pid")
    b = _visit(factory, token_b, "same-pid")
    protocol, source = load_protocol(protocol_path("remote.yaml"))
    with unit_of_work(factory) as s:
        study_c = create_study(s, protocol, source)
        link_c = recruitment.configure_link(
            s, study_c.id, is_open=True, cap=None, id_params=[], key_param=None, actor="t"
        )
        holder = s.get_one(Participant, a.participant_id)
        c = recruitment.visit(s, link_c.token, {}, current_participant=holder)
    assert not c.resumed
    assert len({a.participant_id, b.participant_id, c.participant_id}) == 3
    assert len({a.token, b.token, c.token}) == 3
