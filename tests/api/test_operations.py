"""The operator's view: health and readiness (never behind a writer), `/metrics` during a
live teleop session and who may scrape it, the web process without torch, and abandoned
episodes evicted."""

from __future__ import annotations

import contextvars
import json
import logging
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import httpx
from prometheus_client.parser import text_string_to_metric_families

from api.bots import command, open_socket, receive_until, start, to_teleop
from api.live import LiveServer, live_server
from lfd_study.api.live_episodes import sweep
from lfd_study.api.logging_setup import ContextIds, JsonFormatter, bind_participant, request_id_var
from lfd_study.api.ws.hub import Hub


def _samples(text: str) -> dict[str, float]:
    """Unlabelled samples by name; the database lanes' as `name{lane}`."""
    got: dict[str, float] = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            queued = s.name.startswith("lfd_jobs") and s.labels.get("status") == "queued"
            if not s.labels or queued:
                got[s.name] = s.value
            elif set(s.labels) == {"lane"}:
                got[f"{s.name}{{{s.labels['lane']}}}"] = s.value
    return got


def test_metrics_during_a_teleop_session_and_health(server: LiveServer) -> None:
    to_teleop(server, server.tokens[0])
    with (
        open_socket(server.ws_url, server.tokens[0]) as ws,
        httpx.Client(base_url=server.base_url, timeout=10) as http,
    ):
        ep = start(ws)
        for _ in range(5):
            command(ws, ep, (0.2, 1.0))
        receive_until(ws, ep, "ack")  # a group commit has happened
        r = http.get("/metrics")
        assert r.status_code == 200, r.text
        got = _samples(r.text)
        assert got["lfd_teleop_step_seconds_count"] >= 5
        assert got["lfd_teleop_step_seconds_sum"] > 0
        assert got["lfd_teleop_turnaround_seconds_count"] >= 5
        assert got["lfd_teleop_start_seconds_count"] >= 1
        assert got["lfd_step_commit_seconds_count"] >= 1
        assert got["lfd_steps_stored_total"] >= 1
        # Where a start waits: the socket's link lookup, its claim and the start itself ran
        # in the interactive lane, the group commit in the bulk lane.
        assert got["lfd_db_lane_wait_seconds_count{interactive}"] >= 3
        assert got["lfd_db_lane_run_seconds_sum{interactive}"] > 0
        assert got["lfd_db_lane_run_seconds_count{bulk}"] >= 1
        assert got["lfd_teleop_sessions_live"] == 1
        assert got["lfd_teleop_episodes_live"] == 1
        assert "lfd_jobs" in got
        assert got["process_resident_memory_bytes"] > 0
        # Through a proxy (a forwarded header) the scraper is not known to be local.
        assert http.get("/metrics", headers={"X-Forwarded-For": "203.0.113.9"}).status_code == 404
        health = http.get("/healthz", headers={"X-Request-ID": "probe-1"})
        assert health.json() == {"status": "ok"}
        assert health.headers["x-request-id"] == "probe-1"
        assert (
            len(http.get("/healthz", headers={"X-Request-ID": "bad id!"}).headers["x-request-id"])
            == 16
        )
        assert http.get("/readyz").json() == {"status": "ready"}


def test_json_log_lines_carry_the_request_and_participant_ids() -> None:
    def log_line() -> dict[str, object]:
        request_id_var.set("req-1")
        bind_participant(7)
        record = logging.LogRecord(
            "lfd_study.x", logging.WARNING, __file__, 1, "opened /p/%s", ("secret-token",), None
        )
        ContextIds().filter(record)
        line: dict[str, object] = json.loads(JsonFormatter().format(record))
        return line

    line = contextvars.copy_context().run(log_line)
    assert {k: line[k] for k in ("level", "logger", "message", "request_id", "participant")} == {
        "level": "warning",
        "logger": "lfd_study.x",
        "message": "opened /p/…",
        "request_id": "req-1",
        "participant": 7,
    }


def test_abandoned_episodes_are_evicted_after_their_ttl() -> None:
    hub = Hub()
    hub.episodes.update({5: object(), 6: object()})  # type: ignore[dict-item]
    hub.connections[1] = SimpleNamespace(live=SimpleNamespace(trajectory_id=6))  # type: ignore[assignment]
    memo: dict[int, float] = {}
    assert sweep(hub, 10.0, memo, now=100.0) == []
    assert sweep(hub, 10.0, memo, now=109.0) == []
    assert sweep(hub, 10.0, memo, now=110.0) == [5]
    assert list(hub.episodes) == [6], "an episode a socket holds is never evicted"
    del hub.connections[1]
    assert sweep(hub, 10.0, memo, now=115.0) == []
    assert sweep(hub, 10.0, memo, now=125.0) == [6]
    assert memo == {}


SERVE_WITHOUT_TORCH = """
import json, sys
from fastapi.testclient import TestClient
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.api.ws.protocol import SUBPROTOCOL
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.db.migrate import upgrade
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol

url = sys.argv[1]
upgrade(url)
factory = make_session_factory(make_engine(url))
protocol, source = load_protocol(sys.argv[2])
with unit_of_work(factory) as s:
    study = create_study(s, protocol, source)
    s.flush()
    token = enrol(s, study.id, 1)[0].token
app = create_app(ApiSettings(database_url=url, learning_backend="torch"))
with TestClient(app) as client:
    assert client.get(f"/p/{token}", follow_redirects=False).status_code == 303
    consent = {"phase_index": 0, "version": "c1", "agree": True}
    client.post("/api/participant/consent", json=consent).raise_for_status()
    with client.websocket_connect(
        "/ws/teleop", subprotocols=[SUBPROTOCOL], headers={"cookie": f"lfd_participant={token}"}
    ) as ws:
        mapping = {"rotation": "a", "extension": "b", "dead_zone": 0.0}
        device = {"device": "keyboard", "id": "k", "mapping": mapping}

        def frame():  # the next binary frame (acks may come between)
            while "bytes" not in (message := ws.receive()) or message["bytes"] is None:
                pass
        ws.send_text(json.dumps({"op": "start", "v": 1, "input": device}))
        episode = json.loads(ws.receive_text())
        frame()
        for t in range(3):
            ws.send_text(json.dumps({"op": "command", "episode": episode["episode"],
                "trajectory_id": episode["trajectory_id"], "t": t, "u": [0.0, 1.0], "raw": []}))
            frame()
print("torch" in sys.modules)
"""

PROTOCOL = """
name: no_torch
version: "1"
title: "no torch"
settings: {control_hz: 30, horizon: 20, allow_hc_redo: false, max_hc_attempts: 1}
phases:
  - {kind: consent, id: consent, version: "c1", text: "test"}
  - {kind: hc_demos, id: demos, n: 1}
"""


def test_the_web_process_serves_teleop_without_importing_torch(tmp_path: Path) -> None:
    protocol = tmp_path / "no_torch.yaml"
    protocol.write_text(PROTOCOL)
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            textwrap.dedent(SERVE_WITHOUT_TORCH),
            f"sqlite:///{tmp_path}/s.sqlite3",
            str(protocol),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "False", "torch was imported by the web process"


def test_readiness_and_metrics_answer_while_another_writer_holds_the_database(
    sqlite_url: str, policy_dir: Path
) -> None:
    """Both only read, so on SQLite neither waits for the write lock: a probe that queued
    behind a long write would wait out the busy timeout and call a busy server unready."""
    with live_server(sqlite_url, policy_dir, worker=False) as live:
        writer = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), isolation_level=None)
        try:
            writer.execute("BEGIN IMMEDIATE")  # the one write lock, held
            with httpx.Client(base_url=live.base_url, timeout=5) as http:
                assert http.get("/readyz").json() == {"status": "ready"}
                assert "lfd_jobs" in http.get("/metrics").text
        finally:
            writer.execute("ROLLBACK")
            writer.close()
