"""`repository.remembering`: a unit of work's repeated reads of the phase's trajectories and
the participant's order come from the rows last read, and never outlive a write."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import event, update
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import Trajectory
from lfd_study.study import repository as repo
from lfd_study.study.teleop import start_trajectory


@pytest.fixture
def queries(factory: sessionmaker[Session]) -> Iterator[list[str]]:
    """The SELECTs sent to the trajectories and order_assignments tables, as sent."""
    engine = factory.kw["bind"]
    sent: list[str] = []

    def count(conn: object, cursor: object, statement: str, *args: object) -> None:
        head = statement.lstrip().upper()
        if head.startswith("SELECT") and (
            "FROM TRAJECTORIES" in head or "FROM ORDER_ASSIGNMENTS" in head
        ):
            sent.append(statement)

    event.listen(engine, "before_cursor_execute", count)
    yield sent
    event.remove(engine, "before_cursor_execute", count)


def _teleop_participant(factory: sessionmaker[Session]) -> tuple[int, int]:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    assert task.kind == "teleop"
    return e.participant_id, task.phase_index


def test_a_repeated_read_is_answered_from_memory(
    factory: sessionmaker[Session], queries: list[str]
) -> None:
    pid, phase = _teleop_participant(factory)
    with unit_of_work(factory) as s:
        start_trajectory(s, pid, phase)
    with unit_of_work(factory) as s, repo.remembering(s):
        queries.clear()
        first = repo.phase_trajectories(s, pid, phase)
        order = repo.current_order(s, pid)
        assert len(queries) == 2
        assert repo.phase_trajectories(s, pid, phase) is first
        assert repo.current_order(s, pid) is order
        assert len(queries) == 2  # no query sent for the repeats
        assert len(first) == 1
    with unit_of_work(factory) as s:  # outside the block every read queries
        queries.clear()
        repo.phase_trajectories(s, pid, phase)
        repo.phase_trajectories(s, pid, phase)
        assert len(queries) == 2


def test_a_flush_a_pending_change_and_a_write_statement_make_it_read_again(
    factory: sessionmaker[Session], queries: list[str]
) -> None:
    pid, phase = _teleop_participant(factory)
    with unit_of_work(factory) as s, repo.remembering(s):
        assert repo.phase_trajectories(s, pid, phase) == []
        # A trajectory inserted by the ORM (flushed): the next read sees it.
        info = start_trajectory(s, pid, phase)
        assert [t.id for t in repo.phase_trajectories(s, pid, phase)] == [info.trajectory_id]
        traj = s.get(Trajectory, info.trajectory_id)
        assert traj is not None
        # A change not yet flushed: the read runs its query, which flushes it first.
        traj.phase_index = phase + 1
        assert repo.phase_trajectories(s, pid, phase) == []
        assert [t.id for t in repo.phase_trajectories(s, pid, phase + 1)] == [traj.id]
        assert repo.phase_trajectories(s, pid, phase) == []  # remembered now
        # A write statement sent through the ORM session (no flush): forgotten too.
        queries.clear()
        s.execute(
            update(Trajectory).where(Trajectory.id == traj.id).values(phase_index=phase),
            execution_options={"synchronize_session": False},
        )
        s.expire(traj)
        assert [t.id for t in repo.phase_trajectories(s, pid, phase)] == [traj.id]
        assert len(queries) == 1
        s.rollback()
    with unit_of_work(factory) as s:
        assert repo.phase_trajectories(s, pid, phase) == []  # the rollback undid it all


def test_the_memory_ends_with_the_transaction(
    factory: sessionmaker[Session], queries: list[str]
) -> None:
    pid, phase = _teleop_participant(factory)
    s = factory()
    try:
        with repo.remembering(s):
            assert repo.phase_trajectories(s, pid, phase) == []
            s.commit()
            with unit_of_work(factory) as other:  # another unit of work starts one meanwhile
                start_trajectory(other, pid, phase)
            queries.clear()
            assert len(repo.phase_trajectories(s, pid, phase)) == 1
            assert len(queries) == 1
    finally:
        s.close()


def test_a_block_inside_another_keeps_the_outer_memory(
    factory: sessionmaker[Session], queries: list[str]
) -> None:
    pid, phase = _teleop_participant(factory)
    with unit_of_work(factory) as s, repo.remembering(s):
        with repo.remembering(s):
            repo.phase_trajectories(s, pid, phase)
        queries.clear()
        repo.phase_trajectories(s, pid, phase)
        assert queries == []
