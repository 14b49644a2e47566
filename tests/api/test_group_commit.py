"""The write path of the live sockets: one transaction per tick for every session's steps,
each acknowledged only after it, a refused batch failing alone, episodes ahead of bulk work."""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as dt
import threading
import time

import pytest
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.group_commit import GroupCommitter, commit_group, prepare_group
from lfd_study.api.ws.records import StepRecord
from lfd_study.db.engine import unit_of_work
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.db.models import Participant, Step
from lfd_study.sim.state import SceneState
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.errors import AppError, Conflict, NotFound, SessionEnded
from lfd_study.study.kernel.steps import StepBatch, StepsAck, store_step_batches
from lfd_study.study.protocol import parse_protocol
from lfd_study.study.sessions import claim_live_session
from lfd_study.study.teleop import start_trajectory

PROTOCOL = """
name: group_commit
version: "1"
title: "group commit"
settings: {control_hz: 10, horizon: 50, allow_hc_redo: false, max_hc_attempts: 1}
phases:
  - {kind: consent, id: consent, version: "g1", text: "test"}
  - {kind: hc_demos, id: demos, n: 2}
"""


def _recording(factory: sessionmaker[Session], n: int) -> list[tuple[int, int, int, SceneState]]:
    """`n` participants, each with a live socket session and a trajectory recording:
    (participant, session, trajectory, state)."""
    protocol = parse_protocol(PROTOCOL, "group-commit.yaml")
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, PROTOCOL)
        s.flush()
        ids = [e.participant_id for e in enrol(s, study.id, n)]
    out = []
    for pid in ids:
        with unit_of_work(factory) as s:
            give_consent(s, pid, 0, "g1")
            info = start_trajectory(s, pid, 1)
            sid = claim_live_session(s, pid).session_id
        out.append((pid, sid, info.trajectory_id, SceneState.from_json(info.initial_state)))
    return out


def _steps(state: SceneState, first: int, n: int) -> list[StepRecord]:
    now = dt.datetime.now(dt.UTC)
    return [
        StepRecord(t, state, (0.1, 0.5), {"values": [0.1, 0.5]}, now)
        for t in range(first, first + n)
    ]


def test_one_transaction_per_tick_and_a_refused_batch_fails_alone(
    factory: sessionmaker[Session],
) -> None:
    (p0, q0, t0, s0), (p1, q1, t1, s1), (p2, q2, _, _) = _recording(factory, 3)
    lanes = DatabaseLanes(single_writer=factory.kw["bind"].dialect.name == "sqlite")
    commits: list[tuple[int, int]] = []

    async def run() -> tuple[list[object], int]:
        committer = GroupCommitter(
            factory,
            lanes.bulk,
            lanes.prepare,
            lanes.interactive,
            0.2,
            lambda _s, stored, batches: commits.append((stored, batches)),
        )
        committer.start()
        outcomes = await asyncio.gather(
            committer.record(p0, q0, t0, _steps(s0, 0, 4)),
            committer.record(p1, q1, t1, _steps(s1, 0, 6)),
            committer.record(p2, q2, t0, _steps(s0, 4, 1)),  # another participant's trajectory
            return_exceptions=True,
        )
        # An urgent batch (an episode's end) does not wait for the next tick (here 60 s).
        committer.interval_s = 60.0
        urgent = await asyncio.wait_for(
            committer.record(p0, q0, t0, _steps(s0, 4, 2), urgent=True), 30
        )
        # A batch waiting for its tick goes at once when someone waits behind it.
        waiting = asyncio.ensure_future(committer.record(p1, q1, t1, _steps(s1, 6, 1)))
        await asyncio.sleep(0)
        committer.expedite()
        assert await asyncio.wait_for(waiting, 30) == 6
        await committer.stop()
        return list(outcomes), urgent

    try:
        outcomes, urgent = asyncio.run(run())
    finally:
        lanes.shutdown()
    assert outcomes[:2] == [3, 5]
    assert isinstance(outcomes[2], NotFound)
    assert urgent == 5
    assert commits == [(10, 3), (2, 1), (1, 1)], "one transaction held all three sessions' batches"
    with unit_of_work(factory) as s:
        rows = s.execute(select(Step.trajectory_id, func.count()).group_by(Step.trajectory_id))
        counts = {trajectory_id: n for trajectory_id, n in rows}
    assert counts == {t0: 6, t1: 7}


def test_a_group_refuses_exactly_its_bad_batches_and_stores_every_other(
    factory: sessionmaker[Session],
) -> None:
    """One transaction, checked once for the group: a taken-over socket, a gap and a
    conflicting resend are each refused alone; every other batch — a second batch of the
    same trajectory, a resend after a refused one — is stored as if it came alone."""
    rec = _recording(factory, 5)
    (p0, q0, t0, s0), (p1, q1, t1, s1), (p2, q2, t2, s2), (p3, q3, t3, s3), (p4, q4, t4, s4) = rec
    outcomes, stored = commit_group(
        factory, [(p2, q2, t2, _steps(s2, 0, 3)), (p3, q3, t3, _steps(s3, 0, 3))]
    )
    assert (outcomes, stored) == ([2, 2], 6)
    with unit_of_work(factory) as s:
        claim_live_session(s, p0)  # another tab took p0's session over: q0's writes end
        before = {pid: s.get_one(Participant, pid).last_activity_at for pid in (p0, p1, p2, p3, p4)}
    conflicting = _steps(s3, 2, 2)
    conflicting[0] = dataclasses.replace(conflicting[0], control=(-0.3, 0.2))
    outcomes, stored = commit_group(
        factory,
        [
            (p0, q0, t0, _steps(s0, 0, 3)),  # taken over
            (p1, q1, t1, _steps(s1, 0, 4)),
            (p2, q2, t2, _steps(s2, 5, 2)),  # a gap: t2 continues at 3
            (p3, q3, t3, conflicting),  # t=2 stored with another payload
            (p4, q4, t4, _steps(s4, 0, 2)),
            (p1, q1, t1, _steps(s1, 4, 2)),  # continues p1's batch of this group
            (p3, q3, t3, _steps(s3, 1, 3)),  # a resend of 1..2 and a new 3
        ],
    )
    assert isinstance(outcomes[0], SessionEnded)
    assert isinstance(outcomes[2], Conflict)
    assert "gap" in str(outcomes[2])
    assert isinstance(outcomes[3], Conflict)
    assert "different payload" in str(outcomes[3])
    assert [outcomes[1], outcomes[4], outcomes[5], outcomes[6]] == [3, 1, 5, 3]
    assert stored == 4 + 2 + 2 + 1
    with unit_of_work(factory) as s:
        rows = s.execute(select(Step.trajectory_id, Step.t).order_by(Step.trajectory_id, Step.t))
        ts: dict[int, list[int]] = {}
        for trajectory_id, t in rows:
            ts.setdefault(trajectory_id, []).append(t)
        after = {pid: s.get_one(Participant, pid).last_activity_at for pid in before}
    assert ts == {t1: list(range(6)), t2: [0, 1, 2], t3: [0, 1, 2, 3], t4: [0, 1]}
    assert after[p0] == before[p0]
    assert after[p2] == before[p2]
    assert all(after[p] != before[p] for p in (p1, p3, p4))


@pytest.mark.parametrize("db_url", ["postgres"], indirect=True)
def test_steps_another_server_stored_first_refuse_only_their_batch(
    factory: sessionmaker[Session],
) -> None:
    """Two servers' transactions can race for the same steps (PostgreSQL): the group's one
    INSERT then clashes on the unique key, and only the batch that lost is refused."""
    (p0, q0, t0, s0), (p1, q1, t1, s1) = _recording(factory, 2)
    rival = factory()
    rival_pid = rival.execute(text("SELECT pg_backend_pid()")).scalar_one()
    rival_steps = prepare_group([(p0, q0, t0, _steps(s0, 0, 1))])[0][3]
    assert isinstance(rival_steps, list)
    [ack] = store_step_batches(rival, [StepBatch(t0, rival_steps)])  # inserted, not committed
    assert isinstance(ack, StepsAck)
    assert ack.inserted == 1
    result: list[tuple[list[int | AppError], int]] = []
    failure: list[BaseException] = []

    def run_group() -> None:
        try:
            result.append(
                commit_group(
                    factory, [(p0, q0, t0, _steps(s0, 0, 2)), (p1, q1, t1, _steps(s1, 0, 2))]
                )
            )
        except BaseException as exc:  # shown by the waiting loop, not lost in the thread
            failure.append(exc)

    group = threading.Thread(target=run_group)
    group.start()
    try:
        # The group read no steps of t0 (the rival's are uncommitted) and now waits on them.
        # Each probe is its own transaction: PostgreSQL snapshots pg_stat_activity at a
        # transaction's first look, and the group's backend may connect after that.
        deadline = time.monotonic() + 30
        blocked = (
            f"SELECT count(*) FROM pg_stat_activity WHERE {rival_pid} = ANY(pg_blocking_pids(pid))"
        )
        while True:
            with factory() as probe:
                if probe.execute(text(blocked)).scalar_one():
                    break
            assert not failure, f"the group failed before waiting: {failure[0]!r}"
            assert not result, f"the group finished without waiting: {result[0]!r}"
            assert time.monotonic() < deadline, "the group never waited on the rival's steps"
            time.sleep(0.05)
        rival.commit()
    finally:
        rival.close()
        group.join(30)
    [(outcomes, stored)] = result
    assert isinstance(outcomes[0], Conflict)
    assert "concurrent write" in str(outcomes[0])
    assert outcomes[1] == 1
    assert stored == 2
    with unit_of_work(factory) as s:
        rows = s.execute(select(Step.trajectory_id, Step.t).order_by(Step.trajectory_id, Step.t))
        assert [tuple(r) for r in rows] == [(t0, 0), (t1, 0), (t1, 1)]


@pytest.mark.parametrize(
    ("bulk_max_wait_s", "expected"),
    [
        (60.0, ["bulk running", "interactive", "bulk queued"]),
        # ...unless the bulk job has waited too long: a stream of episodes must not starve it.
        (0.0, ["bulk running", "bulk queued", "interactive"]),
    ],
)
def test_interactive_work_goes_ahead_of_queued_bulk_work(
    bulk_max_wait_s: float, expected: list[str]
) -> None:
    lanes = DatabaseLanes(single_writer=True, bulk_max_wait_s=bulk_max_wait_s)
    order: list[str] = []
    running = threading.Event()
    release = threading.Event()

    def blocking() -> None:
        running.set()
        release.wait(10)
        order.append("bulk running")

    async def run() -> None:
        first = asyncio.ensure_future(lanes.bulk(blocking))
        await asyncio.to_thread(running.wait, 10)
        queued = asyncio.ensure_future(lanes.bulk(order.append, "bulk queued"))
        await asyncio.sleep(0.01)
        interactive = asyncio.ensure_future(lanes.interactive(order.append, "interactive"))
        await asyncio.sleep(0.01)
        release.set()
        await asyncio.gather(first, queued, interactive)

    try:
        asyncio.run(run())
    finally:
        lanes.shutdown()
    assert order == expected


@pytest.mark.parametrize("single_writer", [True, False], ids=["sqlite", "postgresql"])
def test_the_lanes_report_each_jobs_wait_and_run_time(single_writer: bool) -> None:
    """What `/metrics` shows of the lanes: an interactive job queued behind a running bulk
    job reports that wait; a failing observer is logged and the lanes go on."""
    seen: list[tuple[str, float, float]] = []
    lanes = DatabaseLanes(single_writer=single_writer, on_job=lambda *job: seen.append(job))
    release = threading.Event()

    async def run() -> None:
        bulk = asyncio.ensure_future(lanes.bulk(release.wait, 10))
        await asyncio.sleep(0.05)
        interactive = asyncio.ensure_future(lanes.interactive(time.sleep, 0.02))
        await asyncio.sleep(0.2)
        release.set()
        await asyncio.gather(bulk, interactive)

    try:
        asyncio.run(run())
        by_lane = {lane: (waited, ran) for lane, waited, ran in seen}
        assert sorted(by_lane) == ["bulk", "interactive"]
        assert by_lane["bulk"][1] >= 0.2  # it ran until released
        assert by_lane["interactive"][1] >= 0.02
        if single_writer:  # one thread: the interactive job waited for the bulk job
            assert by_lane["interactive"][0] >= 0.15
        else:  # its own threads: no wait behind the bulk thread
            assert by_lane["interactive"][0] < 0.15
    finally:
        lanes.shutdown()

    def failing(lane: str, waited_s: float, ran_s: float) -> None:
        raise RuntimeError("observer bug")

    broken = DatabaseLanes(single_writer=single_writer, on_job=failing)
    try:
        assert asyncio.run(broken.interactive(lambda: 7)) == 7
        assert asyncio.run(broken.bulk(lambda: 8)) == 8
        assert asyncio.run(broken.interactive(lambda: 9)) == 9  # the writer thread lives on
    finally:
        broken.shutdown()
