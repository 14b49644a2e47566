"""Intervention rollouts over the WebSocket: the robot drives with θ_k, the participant
takes over and hands back, the server decides who drives each step, a reconnect never
replays a take-over, and every stored step says who drove it and carries its timing."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from websockets.sync.client import ClientConnection

from api.bots import KEYBOARD, Episode, open_socket, receive_until, to_intervention
from api.live import REPO_ROOT, LiveServer, live_server
from lfd_study.analysis.loader import load_analysis_input
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Driver, Participant, Step, Trajectory, TrajectoryKind
from lfd_study.study.status import participant_progress

PROTOCOL = REPO_ROOT / "tests" / "study" / "protocols" / "tiny_three_arm.yaml"


@pytest.fixture
def server(db_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    # the third participant's balanced order is hg, hc, rc: the HG block comes first
    with live_server(db_url, policy_dir, participants=3, protocol=PROTOCOL) as live:
        yield live


class _Page:
    """What the intervention page does on the socket: a command per step, stamped."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
        self.episode = receive_until(ws, None, "episode")
        self.t = self.episode["t"]
        self.frames: list[Any] = []
        self.driver = self._driver()
        self.sent_at = time.perf_counter() * 1e3
        self.rtt: float | None = None

    def _driver(self) -> dict[str, Any]:
        while True:
            msg = self.ws.recv(timeout=10)
            if isinstance(msg, str):
                data = json.loads(msg)
                if data["op"] == "driver":
                    return dict(data)
                assert data["op"] != "error", data

    def step(self, u: tuple[float, float]) -> Any:
        now = time.perf_counter() * 1e3
        self.ws.send(
            json.dumps(
                {
                    "op": "command",
                    "episode": self.episode["episode"],
                    "trajectory_id": self.episode["trajectory_id"],
                    "t": self.t,
                    "u": list(u),
                    "raw": list(u),
                    "client_ms": now,
                    "frame_t": self.t,
                    "rtt_ms": self.rtt,
                    "shown_ms": now - 1.0,
                }
            )
        )
        self.sent_at = now
        ep = Episode(0, 0, self.t, 0)
        receive_until(self.ws, ep, "frame")
        self.rtt = time.perf_counter() * 1e3 - now
        self.t = ep.t
        self.frames.append(ep.frames[-1])
        return ep.frames[-1]

    def request(self, op: str) -> dict[str, Any]:
        self.ws.send(json.dumps({"op": op, "episode": self.episode["episode"], "t": self.t}))
        return self._driver()


def test_take_over_hand_back_and_reconnect(server: LiveServer) -> None:
    to_intervention(server, PROTOCOL)
    ws = open_socket(server.ws_url, server.tokens[2])
    page = _Page(ws)
    assert page.episode["task"] == "hg_iterations"
    assert page.driver == {"op": "driver", "driver": "robot", "t": 0}
    drove: dict[int, str] = {}
    for _ in range(3):
        t = page.t
        assert not page.step((0.0, 0.0)).human  # the robot drives: its own control
        drove[t] = "robot"
    assert page.request("takeover") == {"op": "driver", "driver": "human", "t": page.t}
    commands = {}
    for _ in range(4):
        t = page.t
        frame = page.step((0.5, 1.0))
        assert frame.human
        assert frame.u == pytest.approx((0.5, 1.0))
        drove[t], commands[t] = "human", (0.5, 1.0)
    assert page.request("handback")["driver"] == "robot"
    t = page.t
    assert not page.step((0.9, 0.9)).human
    drove[t] = "robot"
    # A reload mid-rollout while holding the button: the take-over is not replayed.
    page.request("takeover")
    ws.close()
    ws = open_socket(server.ws_url, server.tokens[2])
    again = _Page(ws)
    assert again.episode["trajectory_id"] == page.episode["trajectory_id"]
    assert again.episode["t"] == page.t  # resumes where it stood
    assert again.driver == {"op": "driver", "driver": "robot", "t": page.t}
    while not (again.frames and again.frames[-1].done):
        t = again.t
        again.step((0.0, 0.0))
        drove[t] = "robot"
    end = receive_until(ws, None, "end")
    assert end["trajectory_id"] == page.episode["trajectory_id"]
    ws.close()
    with unit_of_work(server.factory) as s:
        traj = s.get(Trajectory, page.episode["trajectory_id"])
        assert traj is not None
        assert traj.kind == TrajectoryKind.HG_ROLLOUT
        assert traj.kept
        steps = list(s.scalars(select(Step).where(Step.trajectory_id == traj.id).order_by(Step.t)))
    assert [st.t for st in steps] == list(range(len(steps)))
    assert {st.t: st.driver.value for st in steps} == drove
    for st in steps:
        if st.driver == Driver.HUMAN:
            assert (st.control_rotation, st.control_extension) == commands[st.t]
            assert st.raw_input is not None
        else:
            assert st.raw_input is None
        for column in ("client_time", "client_frame_t", "server_received_at",
                       "server_step_ms", "server_sent_at", "frame_displayed_ms"):  # fmt: skip
            assert getattr(st, column) is not None, (st.t, column)
    assert all(st.round_trip_ms is not None for st in steps if st.t not in (0, page.t))
    with unit_of_work(server.factory) as s:  # what the dashboard shows live
        live = participant_progress(s, s.get(Participant, traj.participant_id), [])
    assert live.round_trip_p95_ms is not None
    assert live.round_trip_p95_ms > 0
    assert not live.latency_flagged  # loopback, far below the protocol's 250 ms
    with unit_of_work(server.factory) as s:  # what the report reads
        data = load_analysis_input(s, server.study_id)
    [record] = [r for r in data.interventions if r.trajectory == str(traj.id)]
    assert (record.iteration, record.human_steps, record.takeovers) == (0, 4, (4,))
    assert {x.condition for x in data.latency} == {"HG"}
    assert len(data.latency) == sum(1 for st in steps if st.driver == Driver.HUMAN)
