"""One socket drives a participant at any instant, and a take-over loses nothing.

A socket dropped with a command in flight and reopened at once, a second tab, a second
server process: the connection that is replaced executes nothing after the new one is
accepted, so the stored demonstration is still exactly the replay of its stored controls
from the initial state, every acknowledged step is stored once, and the episode's end
counts exactly the stored steps (RELIABILITY.md, "Races are faults too").
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import select
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection

from api.bots import KEYBOARD, Episode, command, open_socket, receive_until, start, to_teleop
from api.live import PILOT, LiveServer, free_port, live_server
from lfd_study.api.ws.protocol import decode_frame
from lfd_study.api.ws.step_store import participant_id_for_token
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import ParticipantStatus, Step, Trajectory
from lfd_study.sim.rollout import replay
from lfd_study.sim.state import SceneState
from lfd_study.study.enrolment import set_participant_status
from lfd_study.study.protocol import load_protocol
from lfd_study.study.sim_setup import world_config

DROPS = 50


@pytest.fixture
def server3(db_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    with live_server(db_url, policy_dir, participants=3, worker=False) as live:
        yield live


def _stored(server: LiveServer, trajectory_id: int) -> tuple[SceneState, list[Step]]:
    with unit_of_work(server.factory) as s:
        traj = s.get(Trajectory, trajectory_id)
        assert traj is not None
        steps = list(
            s.scalars(select(Step).where(Step.trajectory_id == trajectory_id).order_by(Step.t))
        )
        s.expunge_all()
        return SceneState.from_json(traj.initial_state), steps


def _assert_exact(
    server: LiveServer, trajectory_id: int, sent: dict[int, set[tuple[float, float]]]
) -> int:
    """Stored steps contiguous from 0; stored state t is the replay of the first t stored
    controls; each stored control is one the client sent for that step."""
    initial, steps = _stored(server, trajectory_id)
    assert [s.t for s in steps] == list(range(len(steps))), "steps are not contiguous"
    controls = np.array([[s.control_rotation, s.control_extension] for s in steps])
    config = world_config(load_protocol(PILOT)[0].settings)
    replayed = replay(config, initial, controls)
    for t, step in enumerate(steps):
        assert replayed.states[t].to_json() == SceneState.from_json(step.state).to_json(), (
            f"stored state {t} is not the replay of the first {t} stored controls"
        )
        assert (step.control_rotation, step.control_extension) in sent[t], (
            f"step {t} stores a control the client never sent for it"
        )
    return len(steps)


def _control(k: int) -> tuple[float, float]:
    """A sweep that keeps the arm away from the pile (no early success), different each step."""
    return (round(math.sin(k * 0.7) * 0.9, 6), round(-0.4 + 0.3 * math.cos(k * 1.3), 6))


def _send_command(ws: ClientConnection, ep: Episode, u: tuple[float, float]) -> None:
    ws.send(
        json.dumps(
            {
                "op": "command",
                "episode": ep.episode,
                "trajectory_id": ep.trajectory_id,
                "t": ep.t,
                "u": list(u),
                "raw": [],
            }
        )
    )


def _drop(ws: ClientConnection, abrupt: bool) -> None:
    """Cut the socket: a TCP reset (a network drop) or a close frame (a reload)."""
    if abrupt:
        ws.socket.setsockopt(
            socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
        )
        ws.socket.close()
    else:
        ws.close()


def test_drops_with_a_command_in_flight_store_exactly_the_replay(server3: LiveServer) -> None:
    drops = 0
    k = 0
    for token in server3.tokens:
        to_teleop(server3, token)
        sent: dict[int, set[tuple[float, float]]] = {}
        acked = -1
        trajectory_id = None
        end = None
        while end is None:
            ws = open_socket(server3.ws_url, token)
            ep = start(ws)
            assert trajectory_id in (None, ep.trajectory_id)
            trajectory_id = ep.trajectory_id
            # Resumed at the last stored step, never behind an acknowledged one.
            assert ep.t >= acked + 1, (ep.t, acked)
            assert ep.acked == ep.t - 1, (ep.t, ep.acked)
            if ep.frames[-1].done:
                end = receive_until(ws, ep, "end")
                ws.close()
                break
            u = _control(k)
            k += 1
            sent.setdefault(ep.t, set()).add(u)
            command(ws, ep, u)  # one step that surely executes
            acked = max(acked, ep.acked)
            if ep.frames[-1].done:
                end = receive_until(ws, ep, "end")
                ws.close()
                break
            u = _control(k)
            k += 1
            sent.setdefault(ep.t, set()).add(u)
            if ep.t == ep.horizon - 1:
                # The episode's last step. Executed in flight, it would end the episode while
                # no socket listens, and the next start would open the participant's next
                # task instead: a drop here tests nothing this test counts.
                command(ws, ep, u)
                end = receive_until(ws, ep, "end")
                ws.close()
                break
            _send_command(ws, ep, u)  # in flight: executed or not, never half
            _drop(ws, abrupt=drops % 2 == 0)
            drops += 1
        assert trajectory_id is not None
        stored = _assert_exact(server3, trajectory_id, sent)
        assert end["t"] == stored, "the episode's end counts exactly the stored steps"
        assert acked < stored
    assert drops >= DROPS, f"only {drops} drops (the trajectories ended early)"


def test_a_drop_with_the_last_command_in_flight_ends_the_episode_or_resumes_it(
    server3: LiveServer,
) -> None:
    """The episode's last step in flight when the socket drops. Three outcomes, by timing:
    not executed, the next start resumes before that step; executed and its frame not sent
    (the socket was gone), the step is stored on the close and the next start resumes the
    episode at its horizon and ends it at once; executed and ended, the next start opens the
    participant's next task. Each way exactly the steps the server executed are stored, they
    replay, and the episode ends. (The second was seen in a run slowed by tracemalloc.)"""
    for i, token in enumerate(server3.tokens):
        to_teleop(server3, token)
        sent: dict[int, set[tuple[float, float]]] = {}
        ws = open_socket(server3.ws_url, token)
        ep = start(ws)
        k = 0
        while ep.t < ep.horizon - 1:
            sent.setdefault(ep.t, set()).add(_control(k))
            command(ws, ep, _control(k))
            k += 1
        last = _control(k)
        sent.setdefault(ep.t, set()).add(last)
        _send_command(ws, ep, last)
        _drop(ws, abrupt=i % 2 == 0)
        with open_socket(server3.ws_url, token) as ws:
            ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
            while True:
                msg = ws.recv(timeout=10)
                if isinstance(msg, str) and json.loads(msg)["op"] in ("episode", "error"):
                    reply = json.loads(msg)
                    break
            resumed = reply["op"] == "episode" and reply["trajectory_id"] == ep.trajectory_id
            if resumed:
                again = Episode(reply["episode"], ep.trajectory_id, reply["t"], reply["horizon"])
                assert again.t in (ep.horizon - 1, ep.horizon), reply
                receive_until(ws, again, "frame")
                if again.t == ep.horizon - 1:  # not executed: the last step is still to come
                    command(ws, again, last)
                assert receive_until(ws, again, "end")["t"] == ep.horizon
            elif reply["op"] == "error":
                assert reply["error"] == "wrong_phase", reply  # the phase is done
        assert _assert_exact(server3, ep.trajectory_id, sent) == ep.horizon
        with unit_of_work(server3.factory) as s:
            traj = s.get(Trajectory, ep.trajectory_id)
            assert traj is not None
            assert traj.finished_at is not None, "the executed last step did not end it"


def _serve(tmp_path: Path, db_url: str, port: int) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "LFD_DATABASE_URL": db_url,
        "LFD_POLICY_DIR": str(tmp_path / "policies-b"),
        "LFD_LEARNING_BACKEND": "feature_ridge",
        "LFD_LOG_LEVEL": "warning",
    }
    return subprocess.Popen(
        [sys.executable, "-m", "lfd_study.cli.main", "serve", "--port", str(port), "--no-worker"],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _wait_up(proc: subprocess.Popen[bytes], port: int) -> None:
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline, "the second server did not come up"
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/participant/ping").status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)


def test_a_takeover_from_another_server_process_closes_the_old_socket(
    server: LiveServer, db_url: str, tmp_path: Path
) -> None:
    """Server A (this process) and server B (`lfd-study serve`) share the database: the
    participant's socket on A is taken over from B; A closes it with `superseded` within a
    second and stores nothing after the take-over; B resumes at the last stored step."""
    port = free_port()
    b = _serve(tmp_path, db_url, port)
    try:
        _wait_up(b, port)
        to_teleop(server, server.tokens[0])
        on_a = open_socket(server.ws_url, server.tokens[0])
        ep_a = start(on_a)
        sent: dict[int, set[tuple[float, float]]] = {}
        for k in range(6):
            u = _control(k)
            sent.setdefault(ep_a.t, set()).add(u)
            command(on_a, ep_a, u)
        on_b = open_socket(f"ws://127.0.0.1:{port}/ws/teleop", server.tokens[0])
        taken = time.monotonic()
        ep_b = start(on_b)
        assert ep_b.trajectory_id == ep_a.trajectory_id
        # Whatever A executed but had not stored is not B's: B goes on from the store.
        stored_at_takeover = len(_stored(server, ep_a.trajectory_id)[1])
        assert ep_b.t == stored_at_takeover
        # A's socket is told why and closed, within a second.
        error = None
        closed_code = None
        try:
            while True:
                msg = on_a.recv(timeout=5)
                if isinstance(msg, str) and json.loads(msg)["op"] == "error":
                    error = json.loads(msg)
        except ConnectionClosed as exc:
            closed_code = exc.rcvd.code if exc.rcvd is not None else None
        waited = time.monotonic() - taken
        assert error is not None
        assert error["error"] == "superseded", error
        assert "open in another tab" in error["message"]
        assert closed_code == 4009
        assert waited < 1.0, f"the old socket closed {waited:.2f} s after the take-over"
        for k in range(6, 12):
            u = _control(k)
            sent.setdefault(ep_b.t, set()).add(u)
            command(on_b, ep_b, u)
        on_b.close()
        deadline = time.monotonic() + 10
        while len(_stored(server, ep_a.trajectory_id)[1]) < ep_b.t:
            assert time.monotonic() < deadline, "B's steps were never stored"
            time.sleep(0.05)
        assert _assert_exact(server, ep_a.trajectory_id, sent) == ep_b.t
    finally:
        b.terminate()
        b.wait(timeout=20)
        if b.stderr is not None:
            b.stderr.close()


def _frames_until_quiet(ws: ClientConnection) -> None:
    """Read until nothing comes for 0.6 s (TimeoutError); a frame means a step executed."""
    while True:
        msg = ws.recv(timeout=0.6)
        assert not isinstance(msg, bytes), "a command was executed while paused"


def test_a_pause_mid_demo_keeps_every_executed_step(server: LiveServer) -> None:
    """The experimenter pauses while commands flow: the socket says so, executes nothing
    after, and every step it executed before is stored; after the resume the episode goes
    on from there and the whole demonstration is still the replay of its controls."""
    token = server.tokens[0]
    to_teleop(server, token)
    pid = participant_id_for_token(server.factory, token)
    sent: dict[int, set[tuple[float, float]]] = {}
    with open_socket(server.ws_url, token) as ws:
        ep = start(ws)
        for k in range(3):
            sent.setdefault(ep.t, set()).add(_control(k))
            command(ws, ep, _control(k))
        with unit_of_work(server.factory) as s:
            set_participant_status(s, pid, ParticipantStatus.PAUSED, reason="t", actor="admin:t")
        k = 3
        status = None
        while status is None:  # keep driving until the socket hears of the pause
            u = _control(k)
            k += 1
            sent.setdefault(ep.t, set()).add(u)
            _send_command(ws, ep, u)
            while True:
                msg = ws.recv(timeout=10)
                if isinstance(msg, bytes):
                    ep.t = decode_frame(msg).t
                    break
                data = json.loads(msg)
                if data["op"] == "status":
                    status = data
                    break
        assert status["status"] == "paused"
        executed = ep.t
        # A command sent now is not executed: no frame comes for it.
        _send_command(ws, ep, (0.0, 0.0))
        with pytest.raises(TimeoutError):
            _frames_until_quiet(ws)
        with unit_of_work(server.factory) as s:
            set_participant_status(s, pid, ParticipantStatus.ACTIVE, reason="t", actor="admin:t")
        assert receive_until(ws, ep, "status")["status"] == "active"
        ep = start(ws)
        assert ep.t == executed, "a step executed before the pause was not kept"
        for _ in range(3):
            sent.setdefault(ep.t, set()).add(_control(k))
            command(ws, ep, _control(k))
            k += 1
    deadline = time.monotonic() + 10
    while len(_stored(server, ep.trajectory_id)[1]) < ep.t:
        assert time.monotonic() < deadline, "the steps were never stored"
        time.sleep(0.05)
    assert _assert_exact(server, ep.trajectory_id, sent) == ep.t
