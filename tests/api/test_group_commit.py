"""The write path of the live sockets: one transaction per tick for every session's steps,
each acknowledged only after it, a refused batch failing alone, episodes ahead of bulk work."""

from __future__ import annotations

import asyncio
import datetime as dt
import threading

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.group_commit import GroupCommitter
from lfd_study.api.ws.records import StepRecord
from lfd_study.db.engine import unit_of_work
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.db.models import Step
from lfd_study.sim.state import SceneState
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.errors import NotFound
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
