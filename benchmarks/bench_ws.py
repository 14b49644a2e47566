"""Teleoperation latency over the real WebSocket, at the protocol's default control rate.

Starts `lfd-study serve` in its own process on a temporary SQLite study, then drives 1 and
10 concurrent teleoperation sessions from this process (asyncio clients sending one command
per 100 ms tick, as the browser does) and reports, per configuration:

- server time, command received -> frame sent, as the server measures it and writes into
  every frame (`server_us`): p50 / p99;
- loopback round trip, command sent -> frame received, measured by the client: p50 / p99;
- bytes per frame (the binary step message) and per step in total (frame + its share of
  the JSON acks).

The 10-session run is repeated while a real training job (the `fast` CNN preset, torch on
one thread) runs in a separate worker process. A bare WebSocket echo at the same rate and
concurrency is the same-run baseline the ratios are taken against.

Targets (issue 5, this 2-core machine): p99 server time <= 5 ms, p99 round trip <= 20 ms with
10 sessions, p99 server time <= 10 ms while training runs.

`--scaling` runs the scaling mode instead (1-40 sessions at 10 and 30 Hz against a
same-stack echo, interleaved; start/end latency and the server's RSS; `ws_scaling.py`
says what and why); `--scaling --quick` a short version of it (1 and 40 sessions, 30 Hz).

`--intervention` runs intervention rollouts instead (10 sessions, the robot's θ_0 forward
pass per robot-driven step; `ws_intervention.py`).

    python benchmarks/bench_ws.py [--seconds S] [--json]
    python benchmarks/bench_ws.py --scaling [--quick] [--servers N] [--repeats R] [--seconds S]
                                  [--arrivals together|spread] [--json]
    python benchmarks/bench_ws.py --intervention [--repeats R] [--seconds S] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.asyncio.client import connect as ws_connect
from websockets.sync.server import serve as sync_serve

from lfd_study.api.ws.protocol import SUBPROTOCOL, decode_frame
from lfd_study.cli.workers import worker_processes

PROTOCOL_YAML = """
name: bench{hz}
version: "1"
title: "WebSocket benchmark"
settings:
  control_hz: {hz}
  horizon: 100
  allow_hc_redo: false
  max_hc_attempts: 1
  policy_preset: fast
phases:
  - {kind: consent, id: consent, version: "b1", text: "benchmark"}
  - {kind: hc_demos, id: demos, n: 400}
"""
KEYBOARD = {
    "device": "keyboard",
    "id": "bench",
    "mapping": {
        "rotation": "a",
        "extension": "b",
        "invert_rotation": False,
        "invert_extension": False,
        "dead_zone": 0.0,
    },
}
TRAINING_DEMOS = 20


@dataclass
class Result:
    name: str
    sessions: int
    steps: int
    server_p50_ms: float
    server_p99_ms: float
    rtt_p50_ms: float
    rtt_p99_ms: float
    frame_bytes: float
    bytes_per_step: float
    training_running: bool | None = None


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


# ------------------------------------------------------------------------------- set-up


def make_study(
    db_url: str, participants: int, *, control_hz: int = 10, demos: int = TRAINING_DEMOS
) -> tuple[list[str], int]:
    """A study with `participants` links, and one more participant with `demos` to train on."""
    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.db.migrate import upgrade
    from lfd_study.sim.rollout import rollout
    from lfd_study.sim.state import SceneState
    from lfd_study.study.consent import give_consent
    from lfd_study.study.enrolment import create_study, enrol
    from lfd_study.study.kernel.steps import StepIn, record_steps
    from lfd_study.study.protocol import parse_protocol
    from lfd_study.study.sim_setup import world_config
    from lfd_study.study.teleop import finish_trajectory, start_trajectory
    from lfd_study.supervisors import ScriptedSupervisor

    upgrade(db_url)
    factory = make_session_factory(make_engine(db_url))
    text = PROTOCOL_YAML.replace("{hz}", str(control_hz))
    protocol = parse_protocol(text, "bench.yaml")
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, text, name=f"bench {control_hz} Hz")
        s.flush()
        enrolled = enrol(s, study.id, participants + 1)
    trainee = enrolled[-1].participant_id
    config = world_config(protocol.settings)
    supervisor = ScriptedSupervisor(config)
    with unit_of_work(factory) as s:
        give_consent(s, trainee, 0, "b1")
    for _ in range(demos):
        with unit_of_work(factory) as s:
            info = start_trajectory(s, trainee, 1)
        demo = rollout(supervisor, config, SceneState.from_json(info.initial_state))
        with unit_of_work(factory) as s:
            record_steps(
                s,
                info.trajectory_id,
                [
                    StepIn(t=i, state=st.to_json(), control=(float(u[0]), float(u[1])))
                    for i, (st, u) in enumerate(demo.pairs())
                ],
            )
            finish_trajectory(s, info.trajectory_id, success=demo.success)
    return [e.token for e in enrolled[:-1]], trainee


def enqueue_training(db_url: str, trainee: int) -> None:
    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.study.training.requests import request_training

    factory = make_session_factory(make_engine(db_url))
    with unit_of_work(factory) as s:
        # Three datasets, three jobs: enough training to cover a measurement window.
        request_training(
            s,
            trainee,
            [("hc", TRAINING_DEMOS), ("hc", TRAINING_DEMOS - 1), ("hc", TRAINING_DEMOS - 2)],
        )


def training_running(db_url: str) -> bool:
    from sqlalchemy import func, select

    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.db.models import Job, JobStatus

    factory = make_session_factory(make_engine(db_url))
    with unit_of_work(factory) as s:
        n = s.scalar(select(func.count()).select_from(Job).where(Job.status == JobStatus.RUNNING))
    return bool(n)


@contextlib.contextmanager
def server_process(db_url: str, port: int, tmp: Path) -> Iterator[str]:
    env = {
        **os.environ,
        "LFD_DATABASE_URL": db_url,
        "LFD_LOG_LEVEL": "warning",
        "LFD_POLICY_DIR": str(tmp / "policies"),
    }
    log = (tmp / "server.log").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "lfd_study.cli.main", "serve", "--port", str(port), "--no-worker"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{base}/api/openapi.json", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                log.flush()
                raise RuntimeError(f"server did not start:\n{(tmp / 'server.log').read_text()}")
            time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        log.close()
        if os.environ.get("BENCH_DEBUG"):
            sys.stderr.write((tmp / "server.log").read_text()[-6000:])


# ------------------------------------------------------------------------------- clients


async def to_teleop(client: httpx.AsyncClient, token: str) -> None:
    r = await client.get(f"/p/{token}", follow_redirects=False)
    if r.status_code != 303:
        raise RuntimeError(f"participant link refused: {r.status_code}")
    state = (await client.get("/api/participant/state")).json()
    if state["task"]["kind"] == "consent":
        r = await client.post(
            "/api/participant/consent", json={"phase_index": 0, "version": "b1", "agree": True}
        )
        r.raise_for_status()


def teleop_socket(base: str, token: str) -> Any:
    """The participant's teleop WebSocket (`async with`), opened as the page opens it."""
    return ws_connect(
        base.replace("http", "ws") + "/ws/teleop",
        subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
        additional_headers={"Cookie": f"lfd_participant={token}"},
        max_size=2**20,
    )


async def session(
    base: str, token: str, seconds: float, warmup: float, out: dict[str, list[float]]
) -> None:
    async with httpx.AsyncClient(base_url=base, timeout=30) as client:
        await to_teleop(client, token)
    async with teleop_socket(base, token) as ws:
        period = 0.1
        start = time.perf_counter()
        measure_from = start + warmup
        stop_at = measure_from + seconds
        episode: dict[str, Any] | None = None
        t = 0
        tick = start
        bytes_down = 0
        while time.perf_counter() < stop_at:
            if episode is None:
                await ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        t = decode_frame(msg).t
                        tick = time.perf_counter()  # the episode starts now
                        break
                    data = json.loads(msg)
                    if data["op"] == "episode":
                        episode = data
                continue
            tick += period
            delay = tick - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            u = [float(np.sin(t / 5.0)) * 0.8, 1.0]
            sent = time.perf_counter()
            await ws.send(
                json.dumps(
                    {
                        "op": "command",
                        "episode": episode["episode"],
                        "trajectory_id": episode["trajectory_id"],
                        "t": t,
                        "u": u,
                        "raw": u,
                    }
                )
            )
            done = False
            while True:
                msg = await ws.recv()
                measuring = sent >= measure_from
                if measuring:
                    bytes_down += len(msg)
                if isinstance(msg, bytes):
                    frame = decode_frame(msg)
                    if frame.t == t + 1:
                        if measuring:
                            out["rtt"].append((time.perf_counter() - sent) * 1e3)
                            if os.environ.get("BENCH_DEBUG") and out["rtt"][-1] > 20:
                                print(
                                    "slow",
                                    t,
                                    round(out["rtt"][-1], 1),
                                    frame.server_us,
                                    file=sys.stderr,
                                )
                            out["server"].append(frame.server_us / 1e3)
                            out["frame_bytes"].append(len(msg))
                        t = frame.t
                        done = frame.done
                        break
                else:
                    data = json.loads(msg)
                    if data["op"] == "error":
                        raise RuntimeError(data)
            if done:
                while True:  # the episode's `end` (after its last steps are committed)
                    msg = await ws.recv()
                    if isinstance(msg, str) and json.loads(msg)["op"] == "end":
                        break
                episode = None
        out["bytes"].append(float(bytes_down))


async def run_sessions(base: str, tokens: list[str], seconds: float) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"rtt": [], "server": [], "frame_bytes": [], "bytes": []}
    warmup = 1.0
    await asyncio.gather(*(session(base, tok, seconds, warmup, out) for tok in tokens))
    return out


def summarise(
    name: str, sessions: int, out: dict[str, list[float]], training: bool | None
) -> Result:
    steps = len(out["rtt"])
    return Result(
        name=name,
        sessions=sessions,
        steps=steps,
        server_p50_ms=pct(out["server"], 50),
        server_p99_ms=pct(out["server"], 99),
        rtt_p50_ms=pct(out["rtt"], 50),
        rtt_p99_ms=pct(out["rtt"], 99),
        frame_bytes=statistics.fmean(out["frame_bytes"]) if out["frame_bytes"] else float("nan"),
        bytes_per_step=sum(out["bytes"]) / steps if steps else float("nan"),
        training_running=training,
    )


# ------------------------------------------------------------------------------- baseline


def echo_baseline(sessions: int, seconds: float) -> Result:
    """A bare WebSocket echo (same library family, same rate and concurrency)."""
    port = free_port()

    def handler(ws: Any) -> None:
        for msg in ws:
            ws.send(msg)

    server = sync_serve(handler, "127.0.0.1", port)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()

    async def one(out: list[float]) -> None:
        async with ws_connect(f"ws://127.0.0.1:{port}") as ws:
            tick = time.perf_counter()
            stop = tick + seconds
            while time.perf_counter() < stop:
                tick += 0.1
                await asyncio.sleep(max(0.0, tick - time.perf_counter()))
                sent = time.perf_counter()
                await ws.send('{"op":"command","t":1,"u":[0.1,1.0]}')
                await ws.recv()
                out.append((time.perf_counter() - sent) * 1e3)

    async def many() -> list[float]:
        out: list[float] = []
        await asyncio.gather(*(one(out) for _ in range(sessions)))
        return out

    rtts = asyncio.run(many())
    server.shutdown()
    return Result("bare echo", sessions, len(rtts), 0.0, 0.0, pct(rtts, 50), pct(rtts, 99), 0, 0)


# ------------------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=None, help="measured seconds per run")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--scaling", action="store_true", help="the scaling mode (ws_scaling.py)")
    parser.add_argument("--quick", action="store_true", help="with --scaling: a short run")
    parser.add_argument(
        "--servers", type=int, default=1, help="with --scaling: web servers on one SQLite file"
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="with --scaling or --intervention"
    )
    parser.add_argument(
        "--arrivals",
        choices=("together", "spread"),
        default="together",
        help="with --scaling: the sessions' episodes in step (today's figures) or spread over "
        "one episode's length",
    )
    parser.add_argument(
        "--intervention", action="store_true", help="intervention rollouts (ws_intervention.py)"
    )
    parser.add_argument(
        "--burst", action="store_true", help="simultaneous page requests (http_burst.py)"
    )
    args = parser.parse_args()
    if args.burst:
        import http_burst

        http_burst.run(args)
        return
    if args.intervention:
        import ws_intervention

        ws_intervention.run(args)
        return
    if args.scaling:
        import ws_scaling

        ws_scaling.run(args)
        return
    args.seconds = args.seconds or 15.0
    results: list[Result] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        db_url = f"sqlite:///{tmp / 'bench.sqlite3'}"
        print("setting up the study (and demos to train on)...", file=sys.stderr)
        tokens, trainee = make_study(db_url, 21)
        port = free_port()
        with server_process(db_url, port, tmp) as base:
            for n, toks in ((1, tokens[:1]), (10, tokens[1:11])):
                print(f"{n} session(s), {args.seconds:.0f} s...", file=sys.stderr)
                out = asyncio.run(run_sessions(base, toks, args.seconds))
                results.append(summarise("teleop", n, out, False))
            print("10 sessions while a training job runs...", file=sys.stderr)
            enqueue_training(db_url, trainee)
            with worker_processes(
                db_url, backend="torch", policy_dir=tmp / "policies", quiet=True, grace_s=20
            ):
                deadline = time.monotonic() + 120
                while not training_running(db_url) and time.monotonic() < deadline:
                    time.sleep(0.2)
                time.sleep(2.0)  # past the start-up of torch, into the epochs
                out = asyncio.run(run_sessions(base, tokens[11:21], args.seconds))
                still = training_running(db_url)
            results.append(summarise("teleop + training", 10, out, still))
        results.append(echo_baseline(10, min(args.seconds, 5.0)))

    if args.json:
        print(json.dumps([asdict(r) for r in results], indent=1))
        return
    echo = results[-1]
    print(
        f"{'run':<20}{'n':>3}{'steps':>7}{'server p50':>12}{'p99':>8}{'RTT p50':>10}{'p99':>8}"
        f"{'frame B':>9}{'B/step':>8}"
    )
    for r in results:
        print(
            f"{r.name:<20}{r.sessions:>3}{r.steps:>7}{r.server_p50_ms:>10.2f}ms{r.server_p99_ms:>6.2f}ms"
            f"{r.rtt_p50_ms:>8.2f}ms{r.rtt_p99_ms:>6.2f}ms{r.frame_bytes:>9.0f}{r.bytes_per_step:>8.0f}"
        )
    one, ten, train = results[0], results[1], results[2]
    print()
    print(f"RTT p50 vs bare echo (10 sessions): {ten.rtt_p50_ms / echo.rtt_p50_ms:.1f}x")
    worst = max(one.server_p99_ms, ten.server_p99_ms)
    verdict = {True: "OK", False: "MISSED"}
    print(f"target p99 server <= 5 ms (1 and 10 sessions): {worst:.2f} ms {verdict[worst <= 5]}")
    print(
        f"target p99 RTT <= 20 ms (10 sessions): {ten.rtt_p99_ms:.2f} ms "
        f"{verdict[ten.rtt_p99_ms <= 20]}"
    )
    print(
        f"target p99 server <= 10 ms while training: {train.server_p99_ms:.2f} ms "
        f"{verdict[train.server_p99_ms <= 10]}"
        f" (training still running at the end: {train.training_running})"
    )


if __name__ == "__main__":
    main()
