"""What a WebSocket demonstration stores, read back from the database.

The convention (`sim.rollout`): stored step t holds the state *before* its control, so
step 0's state is the trajectory's initial state, and replaying the first t stored
controls from the initial state gives stored state t. A store that wrote the state after
each control, or let one participant write into another's trajectory, would pass every
test that only counts steps; these read the steps themselves.
"""

from __future__ import annotations

import datetime as dt
import time

import numpy as np
import pytest
from sqlalchemy import func, select

from api.bots import command, drive, open_socket, start, to_teleop
from api.live import PILOT, LiveServer
from lfd_study.api.ws.group_commit import commit_group
from lfd_study.api.ws.records import StepRecord
from lfd_study.api.ws.step_store import StudyTeleopStore, participant_id_for_token
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Step, Trajectory
from lfd_study.sim.rollout import replay
from lfd_study.sim.state import SceneState
from lfd_study.study.errors import NotFound
from lfd_study.study.protocol import load_protocol
from lfd_study.study.sim_setup import world_config


def _stored(server: LiveServer, trajectory_id: int) -> tuple[SceneState, list[Step]]:
    with unit_of_work(server.factory) as s:
        traj = s.get(Trajectory, trajectory_id)
        assert traj is not None
        steps = list(
            s.scalars(select(Step).where(Step.trajectory_id == trajectory_id).order_by(Step.t))
        )
        s.expunge_all()
        return SceneState.from_json(traj.initial_state), steps


def _assert_replays(server: LiveServer, trajectory_id: int) -> int:
    initial, steps = _stored(server, trajectory_id)
    assert steps, "nothing was stored"
    assert [s.t for s in steps] == list(range(len(steps))), "steps are not contiguous"
    assert SceneState.from_json(steps[0].state).to_json() == initial.to_json(), (
        "step 0 must hold the initial state (the state before its control)"
    )
    controls = np.array([[s.control_rotation, s.control_extension] for s in steps])
    config = world_config(load_protocol(PILOT)[0].settings)
    replayed = replay(config, initial, controls)
    for t, step in enumerate(steps):
        assert replayed.states[t].to_json() == SceneState.from_json(step.state).to_json(), (
            f"stored state {t} is not the replay of the first {t} controls"
        )
    return len(steps)


def test_a_demonstration_stores_the_state_before_each_control(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = drive(ws, start(ws))
    assert ep.end is not None
    stored = _assert_replays(server, ep.trajectory_id)
    assert stored == ep.t  # the episode end counts exactly the stored steps


def test_a_resumed_demonstration_stores_the_same_steps(server: LiveServer) -> None:
    """A reconnect mid-demo resumes at the last stored step; the whole stored episode is
    still the replay of its stored controls from the initial state."""
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = start(ws)
        for _ in range(5):
            command(ws, ep, (0.4, 1.0))
        first = ep.trajectory_id
    # At once: the new socket takes over only after the old one's last batch is stored.
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = start(ws)
        assert ep.trajectory_id == first
        assert ep.t >= 5
        ep = drive(ws, ep)
    _assert_replays(server, first)


def _step_count(server: LiveServer, trajectory_id: int) -> int:
    with unit_of_work(server.factory) as s:
        n = s.scalar(select(func.count()).where(Step.trajectory_id == trajectory_id))
        return int(n or 0)


def _wait_stored(server: LiveServer, trajectory_id: int, n: int) -> None:
    deadline = time.monotonic() + 10
    while _step_count(server, trajectory_id) < n:
        assert time.monotonic() < deadline, f"the {n} executed steps were never stored"
        time.sleep(0.05)


def test_the_store_refuses_another_participants_trajectory(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = start(ws)
        for _ in range(3):
            command(ws, ep, (0.0, 1.0))
    # The socket's last batch commits on the server's flush after the close: wait for
    # every executed step to be stored before taking the "before" picture.
    _wait_stored(server, ep.trajectory_id, ep.t)
    owner = participant_id_for_token(server.factory, server.tokens[0])
    intruder = participant_id_for_token(server.factory, server.tokens[1])
    assert owner != intruder
    before = _stored(server, ep.trajectory_id)[1]
    store = StudyTeleopStore(server.factory, committer=None)  # type: ignore[arg-type]  # finish only
    session_id = store.claim(intruder)  # the intruder's own live session: the fence passes
    record = StepRecord(
        t=len(before),
        state=SceneState.from_json(before[-1].state),
        control=(0.0, 0.0),
        raw_input={},
        server_time=dt.datetime.now(dt.UTC),
    )
    # The group commit's transaction, as the socket's batches take it.
    outcomes, stored = commit_group(
        server.factory, [(intruder, session_id, ep.trajectory_id, [record])]
    )
    assert isinstance(outcomes[0], NotFound)
    assert stored == 0
    with pytest.raises(NotFound):
        store.finish(intruder, session_id, ep.trajectory_id, success=True)
    after = _stored(server, ep.trajectory_id)[1]
    assert [(s.t, s.state) for s in after] == [(s.t, s.state) for s in before]
    assert _step_count(server, ep.trajectory_id) == len(before)
    with unit_of_work(server.factory) as s:
        traj = s.get(Trajectory, ep.trajectory_id)
        assert traj is not None
        assert traj.finished_at is None


def test_the_socket_declines_compression(server: LiveServer) -> None:
    """Frames are ~90-byte binary messages: the server declines permessage-deflate, which
    the client offers (as browsers do), rather than deflating every step on its event loop
    (`api.serving`)."""
    token = server.tokens[0]
    to_teleop(server, token)
    ws = open_socket(server.ws_url, token)
    try:
        assert ws.request is not None
        assert ws.response is not None
        assert "permessage-deflate" in ws.request.headers.get("Sec-WebSocket-Extensions", "")
        assert ws.response.headers.get("Sec-WebSocket-Extensions") is None
    finally:
        ws.close()
