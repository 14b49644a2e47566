"""A synthetic participant completes the pilot protocol through the real server."""

from __future__ import annotations

import time

from sqlalchemy import func, select

from api.bots import drive, label_rollout, open_socket, start, state
from api.live import LiveServer
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Label, Step, Trajectory


def test_bot_completes_the_pilot_and_everything_is_stored(server: LiveServer) -> None:
    c = server.client(server.tokens[0])
    s = state(c)
    assert s["task"]["kind"] == "consent"
    s = c.post(
        "/api/participant/consent",
        json={"phase_index": 0, "version": s["task"]["version"], "agree": True},
    ).json()
    assert s["task"]["kind"] == "instructions"
    s = c.post("/api/participant/advance", json={"phase_index": s["phase_index"]}).json()
    assert s["task"]["kind"] == "watch_robot"
    watch = c.get("/api/participant/watch").json()
    assert len(watch["frames"]) > 1
    s = c.post("/api/participant/advance", json={"phase_index": s["phase_index"]}).json()
    episodes = []
    labelled = []
    deadline = time.monotonic() + 120
    while s["task"]["kind"] != "done":
        assert time.monotonic() < deadline, s
        kind = s["task"]["kind"]
        if kind == "teleop":
            with open_socket(server.ws_url, server.tokens[0]) as ws:
                ep = drive(ws, start(ws))
            assert ep.end is not None
            episodes.append(ep)
        elif kind == "review":
            c.post(
                "/api/participant/teleop/decision",
                json={
                    "phase_index": s["phase_index"],
                    "trajectory_id": s["task"]["trajectory_id"],
                    "redo": False,
                },
            ).raise_for_status()
        elif kind == "label":
            labelled.append(label_rollout(c))
        elif kind == "questionnaire":
            answers = [{"item_id": i["id"], "value": i["max"]} for i in s["task"]["items"]]
            r = c.post(
                "/api/participant/questionnaire",
                json={"phase_index": s["phase_index"], "answers": answers},
            )
            assert r.status_code == 200, r.text
        elif kind == "waiting":
            time.sleep(0.1)
        else:
            raise AssertionError(f"unexpected task {s}")
        s = state(c)

    # practice_hc (1) + initial (2) + hc block (2) demos; practice_rc (1) + rc block (2) rollouts.
    assert len(episodes) >= 5
    assert len(labelled) == 3
    with unit_of_work(server.factory) as db:
        for ep in episodes:
            stored = db.scalars(
                select(Step.t).where(Step.trajectory_id == ep.trajectory_id).order_by(Step.t)
            ).all()
            # Every executed step is stored exactly once, contiguously, and was acknowledged.
            assert list(stored) == list(range(ep.t))
            assert ep.acked == ep.t - 1
            traj = db.get(Trajectory, ep.trajectory_id)
            assert traj is not None
            assert traj.status.value == "complete"
            raw = db.scalars(
                select(Step.raw_input).where(Step.trajectory_id == ep.trajectory_id)
            ).first()
            assert raw is not None
            assert raw["device"] == "keyboard"
            assert raw["mapping"]["dead_zone"] == 0.0
        for rollout in labelled:
            n = db.scalar(
                select(func.count())
                .select_from(Label)
                .where(Label.trajectory_id == rollout["trajectory_id"])
            )
            assert n == len(rollout["frames"]) - 1
