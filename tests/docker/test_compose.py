"""docker/compose.yaml is checked: `docker-compose config` accepts it, and its topology
runs as processes on a real PostgreSQL with no directory shared between them.

The second test reads the services from the compose file itself (so it runs what compose
would run, not a copy): `migrate` migrates a fresh schema; `web1`/`web2` serve on two
ports and `worker1`/`worker2` train, each process in its own working directory (its
`/app/data`). Two synthetic participants take part through the real HTTP and WebSocket
API, every task sent to the other server than the last, until each has its policies
trained and evaluated. The weights then exist only in the database and in the caches of
the processes that wrote or read them. The learner is the ridge backend and the protocol
the store's tiny one, to keep it to seconds; the workers run `lfd-study worker` as compose
does, with `--backend feature_ridge` added.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from sqlalchemy import create_engine, select, text
from tests.conftest import PG_URL, http_client, pg_schema_url

from api.bots import drive, label_rollout, open_socket, start
from api.live import free_port
from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import Evaluation, Participant, Policy, PolicyWeights
from lfd_study.sim.initial_states import HELD_OUT_SIZE
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker" / "compose.yaml"
NGINX = REPO / "docker" / "nginx.conf"
PROTOCOL = REPO / "tests" / "study" / "protocols" / "tiny.yaml"
APP_SERVICES = ("migrate", "web1", "web2", "worker1", "worker2")


def _compose_config() -> dict[str, Any]:
    tool = shutil.which("docker-compose")
    if tool is None:
        pytest.fail(
            "the compose check needs docker-compose: `apt-get install -y docker-compose` "
            "(`make test` installs it when run as root)"
        )
    done = subprocess.run(
        [tool, "-f", str(COMPOSE), "config"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    config: dict[str, Any] = yaml.safe_load(done.stdout)
    return config


def test_compose_file_is_valid_and_shares_no_directory() -> None:
    config = _compose_config()
    services = config["services"]
    assert set(services) == {"db", "proxy", *APP_SERVICES}
    # No named volume (or bind mount) is mounted by two of the app's processes.
    mounts: dict[str, str] = {}
    for name in APP_SERVICES:
        for volume in services[name].get("volumes", []):
            source = volume["source"] if isinstance(volume, dict) else volume.split(":")[0]
            assert source not in mounts, f"{name} and {mounts.get(source)} share {source}"
            mounts[source] = name
    for name in ("web1", "web2"):
        assert "--no-worker" in services[name]["command"]
        assert "ports" not in services[name], "web servers are reached through the proxy"
    # The proxy balances exactly the compose file's web servers, sticky, with the upgrade.
    nginx = NGINX.read_text()
    upstream = re.search(r"upstream lfd_web \{(.*?)\}", nginx, re.S)
    assert upstream is not None
    assert sorted(re.findall(r"server (\w+):8000", upstream.group(1))) == ["web1", "web2"]
    assert "hash $cookie_lfd_participant consistent;" in upstream.group(1)
    ws = re.search(r"location /ws/ \{(.*?)\}", nginx, re.S)
    assert ws is not None
    for line in (
        "proxy_http_version 1.1;",
        "proxy_set_header Upgrade $http_upgrade;",
        "proxy_set_header Connection $connection_upgrade;",
    ):
        assert line in ws.group(1)


def _argv(command: list[str]) -> list[str]:
    """`lfd-study …` as this interpreter runs it."""
    assert command[0] == "lfd-study", command
    return [sys.executable, "-m", "lfd_study.cli.main", *command[1:]]


def _with_port(command: list[str], port: int) -> list[str]:
    out = list(command)
    out[out.index("--port") + 1] = str(port)
    out[out.index("--host") + 1] = "127.0.0.1"
    return out


@pytest.fixture
def schema_url() -> Iterator[str]:
    assert PG_URL is not None
    schema = f"lfd_compose_{uuid.uuid4().hex[:10]}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield pg_schema_url(PG_URL, schema)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def _wait_up(proc: subprocess.Popen[bytes], port: int, log: Path) -> None:
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, log.read_text()[-3000:]
        assert time.monotonic() < deadline, f"server on {port} did not come up"
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/participant/ping").status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)


class Participant2:
    """A synthetic participant whose every task goes to the other server than the last."""

    def __init__(self, token: str, ports: list[int]) -> None:
        self.token, self.ports, self.turn = token, ports, 0
        self.clients = {}
        for port in ports:
            c = http_client(f"http://127.0.0.1:{port}")
            r = c.get(f"/p/{token}", follow_redirects=False)
            assert r.status_code == 303, r.text
            self.clients[port] = c
        self.done = False

    def close(self) -> None:
        for c in self.clients.values():
            c.close()

    def next_port(self) -> int:
        self.turn += 1
        return self.ports[self.turn % len(self.ports)]

    def step(self) -> None:
        port = self.next_port()
        c = self.clients[port]
        s = c.get("/api/participant/state").json()
        task, index = s["task"], s["phase_index"]
        match task["kind"]:
            case "consent":
                body = {"phase_index": index, "version": task["version"], "agree": True}
                c.post("/api/participant/consent", json=body).raise_for_status()
            case "teleop":
                ws_port = self.next_port()  # the socket on the other server
                with open_socket(f"ws://127.0.0.1:{ws_port}/ws/teleop", self.token) as ws:
                    assert drive(ws, start(ws)).end is not None
            case "review":
                body = {"phase_index": index, "trajectory_id": task["trajectory_id"]}
                c.post(
                    "/api/participant/teleop/decision", json={**body, "redo": False}
                ).raise_for_status()
            case "label":
                label_rollout(c)
            case "waiting":
                time.sleep(0.1)
            case "done":
                self.done = True
            case other:
                raise AssertionError(f"unexpected task {other}: {s}")


@pytest.mark.postgres
@pytest.mark.skipif(PG_URL is None, reason="LFD_TEST_POSTGRES_URL is not set")
def test_the_compose_topology_runs_a_study_on_postgres_without_a_shared_directory(
    schema_url: str, tmp_path: Path
) -> None:
    services = _compose_config()["services"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "LFD_LOG_LEVEL": "warning"}
    env.pop("LFD_DATABASE_URL", None)

    def service_env(name: str) -> dict[str, str]:
        own = {k: str(v) for k, v in (services[name].get("environment") or {}).items()}
        return {**env, **own, "LFD_DATABASE_URL": schema_url}

    def home(name: str) -> Path:
        path = tmp_path / name  # the process's /app: nothing else writes here
        path.mkdir()
        return path

    migrated = subprocess.run(
        _argv(services["migrate"]["command"]),
        env=service_env("migrate"),
        cwd=home("migrate"),
        capture_output=True,
        timeout=120,
    )
    assert migrated.returncode == 0, migrated.stderr.decode()[-3000:]

    engine = make_engine(schema_url)
    factory = make_session_factory(engine)
    proto, source = load_protocol(PROTOCOL)
    with unit_of_work(factory) as s:
        study = create_study(s, proto, source, name="compose")
        s.flush()
        tokens = [e.token for e in enrol(s, study.id, 2)]

    procs: list[subprocess.Popen[bytes]] = []
    ports: list[int] = []
    # What the test opens (the processes' stderr files, the participants' HTTP clients),
    # closed once the processes are gone.
    opened = contextlib.ExitStack()
    try:
        for name in ("web1", "web2"):
            port = free_port()
            log = tmp_path / f"{name}.log"
            procs.append(
                subprocess.Popen(
                    _argv(_with_port(services[name]["command"], port)),
                    env={**service_env(name), "LFD_LEARNING_BACKEND": "feature_ridge"},
                    cwd=home(name),
                    stdout=subprocess.DEVNULL,
                    stderr=opened.enter_context(log.open("wb")),
                )
            )
            ports.append(port)
        for name in ("worker1", "worker2"):
            procs.append(
                subprocess.Popen(
                    [*_argv(services[name]["command"]), "--backend", "feature_ridge"],
                    env=service_env(name),
                    cwd=home(name),
                    stdout=subprocess.DEVNULL,
                    stderr=opened.enter_context((tmp_path / f"{name}.log").open("wb")),
                )
            )
        for proc, port, name in zip(procs, ports, ("web1", "web2"), strict=False):
            _wait_up(proc, port, tmp_path / f"{name}.log")

        people = [
            opened.enter_context(contextlib.closing(Participant2(t, ports[::-1] if i else ports)))
            for i, t in enumerate(tokens)
        ]
        deadline = time.monotonic() + 240
        while not all(p.done for p in people):
            assert time.monotonic() < deadline, "the participants did not finish"
            for proc in procs:
                assert proc.poll() is None, "a process of the topology died"
            for p in people:
                if not p.done:
                    p.step()
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        opened.close()

    with unit_of_work(factory) as s:
        for pid in s.scalars(select(Participant.id)):
            policies = s.scalars(select(Policy).where(Policy.participant_id == pid)).all()
            evaluated = {(p.condition, p.n_demos) for p in policies}
            assert {("hc", 2), ("rc", 2), ("hc", 3), ("rc", 3)} <= evaluated
            for policy in policies:
                count = s.scalars(select(Evaluation.id).where(Evaluation.policy_id == policy.id))
                assert len(count.all()) == HELD_OUT_SIZE
                assert policy.weights_path is None
                assert s.get(PolicyWeights, policy.weights_sha256) is not None
        stored = set(s.scalars(select(PolicyWeights.sha256)))
    # Each process's cache holds only weights the database holds; the workers wrote every
    # one, and the web servers fetched the θ_0 their RC rollouts needed into their own.
    cached = {
        name: {p.name.removesuffix(".policy") for p in (tmp_path / name).rglob("*.policy")}
        for name in ("web1", "web2", "worker1", "worker2")
    }
    assert all(c <= stored for c in cached.values())
    assert cached["worker1"] | cached["worker2"] == stored
    assert cached["web1"] | cached["web2"], "no web server fetched weights from the database"
    engine.dispose()
