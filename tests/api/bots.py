"""Synthetic participants that drive the real server through HTTP and the WebSocket."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from sqlalchemy import select
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from api.live import LiveServer
from lfd_study.api.ws.protocol import SUBPROTOCOL, Frame, decode_frame
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Participant
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import Simulation, SyntheticParticipant
from lfd_study.study.tasks import InterventionTask
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors.participants import ParticipantParams

KEYBOARD = {
    "device": "keyboard",
    "id": "keyboard",
    "mapping": {
        "rotation": "ArrowLeft/ArrowRight,A/D",
        "extension": "ArrowUp/ArrowDown,W/S",
        "invert_rotation": False,
        "invert_extension": False,
        "dead_zone": 0.0,
    },
}


def open_socket(ws_url: str, token: str | None, origin: str | None = None) -> ClientConnection:
    headers: dict[str, str] = {}
    if token is not None:
        headers["Cookie"] = f"lfd_participant={token}"
    if origin is not None:
        headers["Origin"] = origin
    # `legacy=True`: the connection itself, for `with` or for a test to close when it means
    # to (a reload, a take-over); websockets' default is moving to a reconnecting iterator.
    return connect(
        ws_url,
        subprotocols=[Subprotocol(SUBPROTOCOL)],
        additional_headers=headers,
        open_timeout=10,
        max_size=2**20,
        legacy=True,
    )


@dataclass
class Episode:
    episode: int
    trajectory_id: int
    t: int
    horizon: int
    frames: list[Frame] = field(default_factory=list)
    acked: int = -1
    end: dict[str, Any] | None = None


def receive_until(
    ws: ClientConnection, ep: Episode | None, want: str, timeout: float = 10.0
) -> dict[str, Any]:
    """Read messages (recording frames and acks) until a JSON message with op `want`."""
    while True:
        msg = ws.recv(timeout=timeout)
        if isinstance(msg, bytes):
            frame = decode_frame(msg)
            if ep is not None:
                ep.frames.append(frame)
                ep.t = frame.t
            if want == "frame":
                return {"op": "frame", "t": frame.t, "done": frame.done}
            continue
        data = json.loads(msg)
        if data["op"] == "ack" and ep is not None:
            ep.acked = data["t"]
        if data["op"] == want:
            return dict(data)
        if data["op"] == "error":
            raise AssertionError(f"server error: {data}")


def start(ws: ClientConnection, device: dict[str, Any] = KEYBOARD) -> Episode:
    ws.send(json.dumps({"op": "start", "v": 1, "input": device}))
    msg = receive_until(ws, None, "episode")
    ep = Episode(
        msg["episode"], msg["trajectory_id"], msg["t"], msg["horizon"], acked=msg["acked_t"]
    )
    receive_until(ws, ep, "frame")
    return ep


def command(ws: ClientConnection, ep: Episode, u: tuple[float, float]) -> None:
    ws.send(
        json.dumps(
            {
                "op": "command",
                "episode": ep.episode,
                "trajectory_id": ep.trajectory_id,
                "t": ep.t,
                "u": list(u),
                "raw": list(u),
            }
        )
    )
    receive_until(ws, ep, "frame")


def drive(ws: ClientConnection, ep: Episode, steps: int | None = None) -> Episode:
    """Push the arm forwards with a little sweep; stop after `steps` or at the episode's end."""
    n = 0
    while steps is None or n < steps:
        last = ep.frames[-1]
        if last.done:
            ep.end = receive_until(ws, ep, "end")
            break
        command(ws, ep, (math.sin(ep.t / 5.0) * 0.8, 1.0))
        n += 1
    return ep


def state(c: httpx.Client) -> dict[str, Any]:
    r = c.get("/api/participant/state")
    assert r.status_code == 200, r.text
    return dict(r.json())


def label_rollout(c: httpx.Client) -> dict[str, Any]:
    """Fetch the rollout to label, label every frame, finish; returns the rollout."""
    r = c.get("/api/participant/rollout")
    assert r.status_code == 200, r.text
    rollout = r.json()
    steps = len(rollout["frames"]) - 1
    for t in range(steps):
        ack = c.put(
            f"/api/participant/rollouts/{rollout['trajectory_id']}/labels/{t}",
            json={"rotation": 0.5, "extension": -0.25, "revision": 1, "client_time": 1.0},
        )
        assert ack.status_code == 200, ack.text
    done = c.post(f"/api/participant/rollouts/{rollout['trajectory_id']}/finish")
    assert done.status_code == 200, done.text
    return dict(rollout)


def to_teleop(server: LiveServer, token: str) -> httpx.Client:
    """Walk a participant to their first demonstration."""
    c = server.client(token)
    s = state(c)
    c.post(
        "/api/participant/consent",
        json={"phase_index": 0, "version": s["task"]["version"], "agree": True},
    )
    c.post("/api/participant/advance", json={"phase_index": 1}).raise_for_status()
    c.get("/api/participant/watch").raise_for_status()
    s = c.post("/api/participant/advance", json={"phase_index": 2}).json()
    assert s["task"]["kind"] == "teleop", s
    return c


def to_intervention(server: LiveServer, protocol: Path) -> None:
    """The third participant (balanced order hg, hc, rc) consents and gives the shared demos
    synthetically, then waits until θ_0 is trained and the intervention phase is theirs."""
    with unit_of_work(server.factory) as s:
        p = s.scalars(select(Participant).where(Participant.enrol_seq == 2)).one()
        pid, code = p.id, p.code
    rng = np.random.default_rng(0)
    synthetic = SyntheticParticipant(pid, code, [], ParticipantParams().draw(rng), rng)
    settings = load_protocol(protocol)[0].settings
    runtime = SimRuntime(FeatureRidgeBackend(), LocalWeights(server.factory))
    sim = Simulation(server.factory, runtime, settings)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        # The task looked at is the one done: θ_0 may finish training between two reads,
        # and the bot must not then take the first rollout the test means to drive.
        task = sim.current_task(synthetic)
        if isinstance(task, InterventionTask):
            return
        if not sim.do(synthetic, task):
            time.sleep(0.1)
    raise AssertionError("never reached the intervention phase")
