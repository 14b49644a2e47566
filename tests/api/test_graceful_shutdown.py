"""A graceful shutdown (SIGTERM) commits the steps in flight and closes sockets with 1012."""

from __future__ import annotations

import pytest
from sqlalchemy import select
from websockets.exceptions import ConnectionClosed

from api.bots import command, open_socket, start, to_teleop
from api.live import LiveServer
from api.test_ws_bad_input import drain
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Step


def test_shutdown_flushes_steps_and_closes_with_1012(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with open_socket(server.ws_url, server.tokens[0]) as ws:
        ep = start(ws)
        for _ in range(6):
            command(ws, ep, (0.5, 1.0))
        server.stop()
        with pytest.raises(ConnectionClosed) as closed:
            drain(ws)
    assert closed.value.rcvd is not None
    assert closed.value.rcvd.code == 1012
    with unit_of_work(server.factory) as db:
        stored = db.scalars(
            select(Step.t).where(Step.trajectory_id == ep.trajectory_id).order_by(Step.t)
        ).all()
    # Every executed step is durable, acknowledged or not yet.
    assert list(stored) == list(range(ep.t))
