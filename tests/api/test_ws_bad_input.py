"""Bad WebSocket input: each case gets an `error` message, then a 4000–4999 close, and the
store is exactly as it was (everything acknowledged before stays, nothing else appears)."""

from __future__ import annotations

import json
from typing import Any

import pytest
from sqlalchemy import select
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from api.bots import Episode, command, open_socket, receive_until, start, to_teleop
from api.live import LiveServer
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Label, Step, Trajectory


def snapshot(server: LiveServer) -> list[Any]:
    with unit_of_work(server.factory) as db:
        steps = db.execute(
            select(Step.trajectory_id, Step.t, Step.payload_sha256).order_by(Step.id)
        ).all()
        trajs = db.execute(
            select(Trajectory.id, Trajectory.status, Trajectory.kept).order_by(Trajectory.id)
        ).all()
        labels = db.execute(select(Label.id, Label.payload_sha256).order_by(Label.id)).all()
    return [list(map(tuple, steps)), list(map(tuple, trajs)), list(map(tuple, labels))]


def settled_episode(server: LiveServer, ws: ClientConnection, steps: int = 3) -> Episode:
    ep = start(ws)
    for _ in range(steps):
        command(ws, ep, (0.2, 1.0))
    while ep.acked < ep.t - 1:
        receive_until(ws, ep, "ack")
    return ep


def expect_error(ws: ClientConnection, code: int, error: str) -> dict[str, Any]:
    while True:
        try:
            msg = ws.recv(timeout=10)
        except ConnectionClosed as early:
            raise AssertionError(f"closed ({early.rcvd}) before an error message") from None
        if isinstance(msg, str):
            data = json.loads(msg)
            if data["op"] == "error":
                break
    assert (data["code"], data["error"]) == (code, error), data
    assert data["message"]
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None
    assert closed.value.rcvd.code == code
    return dict(data)


def drain(ws: ClientConnection) -> None:
    """Read until the socket closes (raises ConnectionClosed)."""
    while True:
        ws.recv(timeout=10)


def cmd(ep: Episode, **over: Any) -> str:
    msg = {
        "op": "command",
        "episode": ep.episode,
        "trajectory_id": ep.trajectory_id,
        "t": ep.t,
        "u": [0, 0],
        "raw": [],
    }
    msg.update(over)
    return json.dumps(msg)


CASES: list[tuple[str, Any, int, str]] = [
    ("malformed_json", lambda ep: '{"op": "command", "t":', 4000, "malformed_json"),
    ("nan", lambda ep: cmd(ep).replace('"u": [0, 0]', '"u": [NaN, 0]'), 4000, "malformed_json"),
    ("wrong_type", lambda ep: cmd(ep, t=str(ep.t)), 4001, "invalid_field"),
    ("huge_number", lambda ep: cmd(ep, u=[1e308, 0]), 4001, "invalid_field"),
    ("huge_integer", lambda ep: cmd(ep, t=10**40), 4001, "invalid_field"),
    ("out_of_bounds", lambda ep: cmd(ep, u=[1.0001, 0]), 4001, "invalid_field"),
    ("unknown_op", lambda ep: json.dumps({"op": "teleport", "x": 1}), 4002, "unknown_op"),
    ("replay", lambda ep: cmd(ep, t=ep.t - 1), 4003, "replay"),
    ("out_of_order", lambda ep: cmd(ep, t=ep.t + 5), 4003, "out_of_order"),
    ("oversize", lambda ep: cmd(ep, raw=[0.0] * 2000), 4004, "too_large"),
    ("wrong_episode", lambda ep: cmd(ep, episode=ep.episode + 1), 4008, "wrong_episode"),
    ("extra_field", lambda ep: cmd(ep, participant_id=1), 4001, "invalid_field"),
]


@pytest.mark.parametrize(("name", "make", "code", "error"), CASES, ids=[c[0] for c in CASES])
def test_bad_message_is_refused_and_nothing_changes(
    server: LiveServer, name: str, make: Any, code: int, error: str
) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = settled_episode(server, ws)
        before = snapshot(server)
        ws.send(make(ep))
        expect_error(ws, code, error)
    assert snapshot(server) == before
    # The participant resumes where the store says, at the next step.
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        again = start(ws)
        assert (again.trajectory_id, again.t) == (ep.trajectory_id, ep.t)


def test_binary_messages_are_refused(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        settled_episode(server, ws)
        before = snapshot(server)
        ws.send(b"\x01\x02\x03")
        expect_error(ws, 4000, "binary_not_accepted")
    assert snapshot(server) == before


def test_commands_for_another_participants_trajectory(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    to_teleop(server, server.tokens[1])
    with open_socket(server.ws_url, server.tokens[0]) as a:
        ep_a = settled_episode(server, a)
    with open_socket(server.ws_url, server.tokens[1]) as b:
        ep_b = settled_episode(server, b)
        before = snapshot(server)
        # Participant B names A's trajectory (B's own episode serial, A's id and next t).
        b.send(cmd(ep_b, trajectory_id=ep_a.trajectory_id, t=ep_a.t))
        expect_error(b, 4008, "wrong_trajectory")
    assert snapshot(server) == before


def test_frames_beyond_the_transport_limit_close_the_socket(server: LiveServer) -> None:
    """The server refuses the frame from its header and closes (1009, or the app's 4004).
    It does not read the rest, so on a busy machine its close can reach the client as a
    reset while the client is still sending: then no close frame arrives, but the socket
    is closed all the same, and either way nothing is stored."""
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        settled_episode(server, ws)
        before = snapshot(server)
        with pytest.raises(ConnectionClosed) as closed:
            _send_then_drain(ws, "x" * (2 << 20))
        if closed.value.rcvd is not None:
            assert closed.value.rcvd.code in (1009, 4004)
        else:  # reset while sending: the server dropped the connection
            assert any(isinstance(e, OSError) for e in _chain(closed.value)), closed.value
    assert snapshot(server) == before


def _send_then_drain(ws: ClientConnection, text: str) -> None:
    ws.send(text)
    drain(ws)


def _chain(exc: BaseException) -> list[BaseException]:
    """The exception and what caused it, link by link."""
    out: list[BaseException] = []
    current: BaseException | None = exc
    while current is not None and current not in out:
        out.append(current)
        current = current.__cause__ or current.__context__
    return out


@pytest.mark.parametrize(
    ("token", "origin", "code", "error"),
    [
        (None, None, 4005, "unauthenticated"),
        ("not-a-real-token", None, 4005, "unauthenticated"),
        ("ok", "http://evil.example", 4006, "forbidden_origin"),
    ],
    ids=["no_cookie", "unknown_token", "foreign_origin"],
)
def test_handshake_checks(
    server: LiveServer, token: str | None, origin: str | None, code: int, error: str
) -> None:
    real = server.tokens[0] if token == "ok" else token
    with open_socket(server.ws_url, real, origin=origin) as ws:
        expect_error(ws, code, error)


def test_same_origin_is_accepted(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0], origin=server.base_url) as ws:
        assert start(ws).t == 0


def test_missing_subprotocol_is_refused(server: LiveServer) -> None:
    try:
        ws = connect(
            server.ws_url, additional_headers={"Cookie": f"lfd_participant={server.tokens[0]}"}
        )
    except InvalidStatus:  # pragma: no cover - some clients refuse an unoffered subprotocol
        return
    with ws:
        expect_error(ws, 4011, "version")


def test_a_second_socket_supersedes_the_first_and_resumes(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as first:
        ep = start(first)
        for _ in range(4):
            command(first, ep, (0.0, 1.0))
        with open_socket(server.ws_url, server.tokens[0]) as second:
            resumed = start(second)
            expect_error(first, 4009, "superseded")
            # Nothing sent before the takeover is lost or executed twice.
            assert (resumed.trajectory_id, resumed.t) == (ep.trajectory_id, ep.t)
            assert resumed.acked == ep.t - 1
