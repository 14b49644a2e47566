"""Labels: revisions keep their history; bad input leaves stored labels untouched."""

from __future__ import annotations

import math

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, store_counts, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.labelling import finish_labelling, record_label
from lfd_study.study.tasks import (
    LabelTask,
)


def test_labels_keep_history_and_refuse_bad_input(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    p = synthetic(e)
    task = walk_to(factory, p, "practice_rc")
    assert isinstance(task, LabelTask)
    assert task.trajectory is None
    from tests.study.helpers import simulation

    sim = simulation(factory)
    info = sim._robot_rollout(p, task.phase_index)
    tid = info.trajectory_id
    with unit_of_work(factory) as s:
        n_steps = repo.step_count(s, tid)
        robot = repo.trajectory_steps(s, tid)
        assert all(st.driver.value == "robot" for st in robot)
    with unit_of_work(factory) as s:
        assert not record_label(s, tid, 0, 0.5, 0.5).duplicate
        assert record_label(s, tid, 0, 0.5, 0.5).duplicate
        assert not record_label(s, tid, 0, -0.5, 0.1, revision=2).duplicate  # an edit
    with unit_of_work(factory) as s:
        before = store_counts(s)
    for call, error in [
        (lambda s: record_label(s, tid, 0, 0.9, 0.9), Conflict),  # rev 1 differs
        (lambda s: record_label(s, tid, 0, 0.9, 0.9, revision=4), Conflict),  # skip
        (lambda s: record_label(s, tid, n_steps + 5, 0.1, 0.1), NotFound),
        (lambda s: record_label(s, tid, 1, math.nan, 0.1), InvalidInput),
        (lambda s: record_label(s, tid, 1, 0.1, -1.01), InvalidInput),
        (lambda s: record_label(s, 999999, 1, 0.1, 0.1), NotFound),
    ]:
        with pytest.raises(error), unit_of_work(factory) as s:
            call(s)
        with unit_of_work(factory) as s:
            assert store_counts(s) == before
    with pytest.raises(Conflict, match="label at least"), unit_of_work(factory) as s:
        finish_labelling(s, tid)  # the pilot needs half the frames labelled
    with unit_of_work(factory) as s:
        for t in range(1, n_steps):
            record_label(s, tid, t, 0.2, 0.3)
        result = finish_labelling(s, tid)
    assert result.kept
    with unit_of_work(factory) as s:
        versions = repo.label_versions(s, tid, 0)
        assert [(v.revision, v.rotation) for v in versions] == [(1, 0.5), (2, -0.5)]
        assert repo.latest_labels(s, tid)[0].revision == 2
    with pytest.raises(Conflict), unit_of_work(factory) as s:
        record_label(s, tid, 0, 0.1, 0.1, revision=3)  # closed once finished
