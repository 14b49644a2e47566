"""Questionnaire answers are validated against the protocol and idempotent."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    Participant,
    ParticipantStatus,
    QuestionnaireAnswer,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
)
from lfd_study.study.questionnaires import answer_questionnaire
from lfd_study.study.tasks import (
    QuestionnaireTask,
    get_current_task,
)


def test_questionnaire_answers_are_validated_and_idempotent(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory, protocol_file="laskey2017_consistency.yaml")
    # Walk through consent, instructions, practice and the consistency phases.
    p = synthetic(e)
    task = walk_to(factory, p, "questionnaire", protocol_file="laskey2017_consistency.yaml")
    index = task.phase_index
    assert isinstance(task, QuestionnaireTask)
    assert task.items[0].id == "relabel_difficulty"
    pid = e.participant_id
    for answers, message in [
        ({}, "needs an answer"),
        ({"relabel_difficulty": 8}, "outside"),
        ({"relabel_difficulty": 2.5}, "step"),
        ({"relabel_difficulty": "a lot"}, "number"),
        ({"relabel_difficulty": 3, "extra": 1}, "unknown"),
    ]:
        with pytest.raises(InvalidInput, match=message), unit_of_work(factory) as s:
            answer_questionnaire(s, pid, index, answers)
    with unit_of_work(factory) as s:
        assert not answer_questionnaire(s, pid, index, {"relabel_difficulty": 3}).duplicate
    with unit_of_work(factory) as s:
        assert answer_questionnaire(s, pid, index, {"relabel_difficulty": 3}).duplicate
        with pytest.raises(Conflict):
            answer_questionnaire(s, pid, index, {"relabel_difficulty": 4})
        assert s.scalar(select(func.count()).select_from(QuestionnaireAnswer)) == 1
        assert get_current_task(s, pid).kind == "done"
        participant = s.get(Participant, pid)
        assert participant is not None
        assert participant.status == ParticipantStatus.COMPLETED
        # the relabel trajectories copy the teleop demos step for step
        relabels = [
            t
            for t in repo.participant_trajectories(s, pid)
            if t.kind.value == "consistency_relabel"
        ]
        assert len(relabels) == 5
        for r in relabels:
            assert r.source_trajectory_id is not None
            src = repo.trajectory_steps(s, r.source_trajectory_id)
            dst = repo.trajectory_steps(s, r.id)
            assert [(a.t, a.state, a.control_rotation) for a in src] == [
                (b.t, b.state, b.control_rotation) for b in dst
            ]
            assert repo.labelled_step_count(s, r.id) == len(dst)
