"""The pile shown before Begin is the one the demonstration then starts from."""

from __future__ import annotations

import time

import pytest
from tests.conftest import holding_write_lock

from api.bots import open_socket, start, to_teleop
from api.live import LiveServer


def test_preview_is_the_episodes_first_frame_and_writes_nothing(server: LiveServer) -> None:
    c = to_teleop(server, server.tokens[0])
    first = c.get("/api/participant/teleop/preview")
    assert first.status_code == 200, first.text
    assert first.headers["cache-control"] == "no-store"
    again = c.get("/api/participant/teleop/preview").json()
    assert again == first.json()  # nothing was started by looking
    preview = first.json()
    state = c.get("/api/participant/state").json()
    assert state["task"]["resume_t"] is None
    assert preview["phase_index"] == state["task"]["phase_index"]
    ws = open_socket(server.ws_url, server.tokens[0])
    try:
        ep = start(ws)
    finally:
        ws.close()
    frame = ep.frames[0]  # the socket sends float32 poses
    assert frame.t == 0
    assert preview["frame"]["t"] == 0
    assert preview["frame"]["arm"] == pytest.approx(list(frame.arm), abs=1e-4)
    assert [list(b) for b in frame.bodies] == [
        pytest.approx(b, abs=1e-4) for b in preview["frame"]["bodies"]
    ]
    # A recording attempt previews its own pile.
    assert c.get("/api/participant/teleop/preview").json() == preview


def test_no_preview_outside_a_demonstration(server: LiveServer) -> None:
    c = server.client(server.tokens[1])
    r = c.get("/api/participant/teleop/preview")
    assert r.status_code == 409, r.text


def test_preview_answers_while_a_writer_holds_the_database(server: LiveServer) -> None:
    """The preview reads in a read-only transaction: on SQLite it does not queue for the
    write lock (its pile's draw would otherwise hold every socket's group commit)."""
    c = to_teleop(server, server.tokens[0])
    with holding_write_lock(server.factory):
        began = time.perf_counter()
        r = c.get("/api/participant/teleop/preview", timeout=5.0)
        assert r.status_code == 200, r.text
        assert time.perf_counter() - began < 3.0
