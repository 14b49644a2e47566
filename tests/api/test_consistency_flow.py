"""The consistency phase: a participant relabels their own teleoperated demonstrations in
the RC interface; the relabel trajectories are copies of those demos (same states), the
executed controls are not shown, and each label is stored against the copied step."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select

from api.bots import drive, label_rollout, open_socket, start, state
from api.live import LiveServer, live_server
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Label, Step, Trajectory, TrajectoryKind

PROTOCOL = Path(__file__).parent / "protocols" / "consistency_short.yaml"


@pytest.fixture
def consistency_server(db_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    with live_server(db_url, policy_dir, participants=1, protocol=PROTOCOL, worker=False) as s:
        yield s


def test_relabel_own_demos(consistency_server: LiveServer) -> None:
    server = consistency_server
    c = server.client(server.tokens[0])
    s = state(c)
    c.post(
        "/api/participant/consent", json={"phase_index": 0, "version": "t1", "agree": True}
    ).raise_for_status()
    teleop_ids = []
    for _ in range(2):
        assert state(c)["task"]["kind"] == "teleop"
        with open_socket(server.ws_url, server.tokens[0]) as ws:
            teleop_ids.append(drive(ws, start(ws)).trajectory_id)
    relabelled = []
    for _ in range(2):
        s = state(c)
        assert s["task"]["kind"] == "label"
        assert s["task"]["phase_kind"] == "consistency_relabel"
        rollout = label_rollout(c)
        assert rollout["show_executed"] is False
        relabelled.append(rollout)
    s = state(c)
    assert s["task"]["kind"] == "questionnaire"
    items = s["task"]["items"]
    assert {i["id"] for i in items} >= {"relabel_difficulty", "tlx_mental", "tlx_frustration"}
    tlx = next(i for i in items if i["id"] == "tlx_performance")
    assert (tlx["min"], tlx["max"], tlx["step"]) == (0, 100, 5)
    assert tlx["anchors"] == ["perfect", "failure"]
    answers = [{"item_id": i["id"], "value": i["min"]} for i in items]
    r = c.post(
        "/api/participant/questionnaire", json={"phase_index": s["phase_index"], "answers": answers}
    )
    assert r.status_code == 200, r.text
    assert r.json()["task"]["kind"] == "done"

    with unit_of_work(server.factory) as db:
        for source_id, rollout in zip(teleop_ids, relabelled, strict=True):
            copy = db.get(Trajectory, rollout["trajectory_id"])
            assert copy is not None
            assert copy.kind == TrajectoryKind.CONSISTENCY_RELABEL
            assert copy.source_trajectory_id == source_id
            own = db.scalars(
                select(Step.state).where(Step.trajectory_id == source_id).order_by(Step.t)
            ).all()
            copied = db.scalars(
                select(Step.state).where(Step.trajectory_id == copy.id).order_by(Step.t)
            ).all()
            assert list(own) == list(copied)
            labels = db.scalars(
                select(Label.t).where(Label.trajectory_id == copy.id).order_by(Label.t)
            ).all()
            assert list(labels) == list(range(len(own)))
