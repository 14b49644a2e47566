"""Intervention rollouts over the real WebSocket (`bench_ws.py --intervention`).

10 participants each at an hg_iterations phase with their own θ_0 (the `fast` CNN preset,
trained by a real torch worker on two demonstrations). Each session sends a command per
100 ms tick as the intervention page does; the robot drives (the server runs θ_0's
forward pass for every robot-driven step), and in every episode the participant takes
over for steps 30–39 and hands back. Reported, from the server's own per-frame
`server_us`: p50 / p99 server time of robot-driven steps and, as the same-run baseline,
of the participant-driven ones (no forward pass), and their ratio; the load average
before and after. Medians over `--repeats` runs (default 3, each on a fresh server with
the same trained policies), with every run's p99 printed beside them. Target (issue 15,
this 2-core machine): p99 server time per robot step <= 5 ms at 10 sessions with the
`fast` preset; a figure measured at a load average above 3 is printed but not claimed.

    python benchmarks/bench_ws.py --intervention [--repeats R] [--seconds S] [--json]
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench_ws import KEYBOARD, free_port, pct, server_process, teleop_socket
from lfd_study.api.ws.protocol import decode_frame
from lfd_study.cli.workers import worker_processes

PROTOCOL_YAML = """
name: bench_hg
version: "1"
title: "WebSocket benchmark: interventions"
settings:
  control_hz: 10
  horizon: 100
  allow_hc_redo: false
  policy_preset: fast
phases:
  - {kind: consent, id: consent, version: "b1", text: "benchmark"}
  - {kind: hc_demos, id: demos, n: 2}
  - {kind: hg_iterations, id: hg, iterations: 1, n: 200, speed: 1.0}
"""
TAKEOVER = range(30, 40)


def make_study(db_url: str, participants: int) -> list[str]:
    """`participants` links, each past two quick demonstrations (θ_0 requested on entry)."""
    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.db.migrate import upgrade
    from lfd_study.sim.state import SceneState
    from lfd_study.sim.world import SingulationWorld
    from lfd_study.study.consent import give_consent
    from lfd_study.study.enrolment import create_study, enrol
    from lfd_study.study.kernel.steps import StepIn, record_steps
    from lfd_study.study.protocol import parse_protocol
    from lfd_study.study.sim_setup import world_config
    from lfd_study.study.teleop import finish_trajectory, start_trajectory

    upgrade(db_url)
    factory = make_session_factory(make_engine(db_url))
    protocol = parse_protocol(PROTOCOL_YAML, "bench_hg.yaml")
    config = world_config(protocol.settings)
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, PROTOCOL_YAML, name="bench interventions")
        s.flush()
        enrolled = enrol(s, study.id, participants)
    for e in enrolled:
        with unit_of_work(factory) as s:
            give_consent(s, e.participant_id, 0, "b1")
        for _ in range(2):  # a sweeping push: cheap, and enough to train on
            with unit_of_work(factory) as s:
                info = start_trajectory(s, e.participant_id, 1)
            world = SingulationWorld(config)
            world.reset_to(SceneState.from_json(info.initial_state))
            steps = []
            for t in range(40):
                u = (float(np.sin(t / 5.0)) * 0.8, 1.0)
                steps.append(StepIn(t=t, state=world.state().to_json(), control=u))
                world.step(np.array(u))
            with unit_of_work(factory) as s:
                record_steps(s, info.trajectory_id, steps)
                finish_trajectory(s, info.trajectory_id, success=world.is_success())
    return [e.token for e in enrolled]


def policies_trained(db_url: str, participants: int) -> bool:
    from sqlalchemy import func, select

    from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
    from lfd_study.db.models import Policy

    with unit_of_work(make_session_factory(make_engine(db_url))) as s:
        n = s.scalar(select(func.count()).select_from(Policy).where(Policy.condition == "hg"))
    return (n or 0) >= participants


async def session(base: str, token: str, seconds: float, out: dict[str, list[float]]) -> None:
    async with teleop_socket(base, token) as ws:
        stop_at = time.perf_counter() + 1.0 + seconds
        measure_from = time.perf_counter() + 1.0
        episode: dict[str, Any] | None = None
        t = 0
        tick = time.perf_counter()
        while time.perf_counter() < stop_at:
            if episode is None:
                await ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        t = decode_frame(msg).t
                        tick = time.perf_counter()
                        break
                    data = json.loads(msg)
                    if data["op"] == "episode":
                        episode = data
                    elif data["op"] == "error":
                        raise RuntimeError(data)
                continue
            if t in (TAKEOVER.start, TAKEOVER.stop):
                op = "takeover" if t == TAKEOVER.start else "handback"
                await ws.send(json.dumps({"op": op, "episode": episode["episode"], "t": t}))
            tick += 0.1
            await asyncio.sleep(max(0.0, tick - time.perf_counter()))
            u = [0.0, -1.0]
            sent = time.perf_counter()
            await ws.send(
                json.dumps(
                    {"op": "command", "episode": episode["episode"],
                     "trajectory_id": episode["trajectory_id"], "t": t, "u": u, "raw": u,
                     "client_ms": sent * 1e3, "frame_t": t, "rtt_ms": None, "shown_ms": None}
                )
            )  # fmt: skip
            done = False
            while True:
                msg = await ws.recv()
                if isinstance(msg, bytes):
                    frame = decode_frame(msg)
                    if frame.t == t + 1:
                        if sent >= measure_from:
                            key = "human" if frame.human else "robot"
                            out[key].append(frame.server_us / 1e3)
                            out["rtt"].append((time.perf_counter() - sent) * 1e3)
                        t, done = frame.t, frame.done
                        break
                elif json.loads(msg)["op"] == "error":
                    raise RuntimeError(msg)
            if done:
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, str) and json.loads(msg)["op"] == "end":
                        break
                episode = None


async def run_sessions(base: str, tokens: list[str], seconds: float) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"robot": [], "human": [], "rtt": []}
    await asyncio.gather(*(session(base, tok, seconds, out) for tok in tokens))
    return out


def measure(db_url: str, tmp: Path, tokens: list[str], seconds: float) -> dict[str, Any]:
    """One run: a fresh server, every session for `seconds`; its percentiles and load."""
    load_before = os.getloadavg()[0]
    with server_process(db_url, free_port(), tmp) as base:
        out = asyncio.run(run_sessions(base, tokens, seconds))
    return {
        "robot_steps": len(out["robot"]),
        "human_steps": len(out["human"]),
        "robot_server_p50_ms": pct(out["robot"], 50),
        "robot_server_p99_ms": pct(out["robot"], 99),
        "human_server_p50_ms": pct(out["human"], 50),
        "human_server_p99_ms": pct(out["human"], 99),
        "rtt_p99_ms": pct(out["rtt"], 99),
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
    }


def run(args: Any) -> None:
    seconds = args.seconds or 20.0
    repeats = args.repeats or 3
    sessions = 10
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        db_url = f"sqlite:///{tmp / 'bench.sqlite3'}"
        print("setting up 10 participants and training their θ_0 (fast)...", file=sys.stderr)
        tokens = make_study(db_url, sessions)
        with worker_processes(db_url, backend="torch", policy_dir=tmp / "policies", quiet=True):
            deadline = time.monotonic() + 900
            while not policies_trained(db_url, sessions):
                if time.monotonic() > deadline:
                    raise RuntimeError("θ_0 was not trained in 15 minutes")
                time.sleep(1.0)
        runs = []
        for k in range(repeats):
            print(
                f"run {k + 1}/{repeats}: {sessions} sessions, {seconds:.0f} s...", file=sys.stderr
            )
            runs.append(measure(db_url, tmp, tokens, seconds))
    result: dict[str, Any] = {"sessions": sessions, "repeats": repeats}
    for key in runs[0]:
        result[key] = statistics.median(r[key] for r in runs)
    result["robot_server_p99_ms_runs"] = [round(r["robot_server_p99_ms"], 2) for r in runs]
    result["load_max"] = max(max(r["load_before"], r["load_after"]) for r in runs)
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"medians over {repeats} runs of {seconds:.0f} s (a fresh server each):")
    for key, value in result.items():
        print(f"{key:<26}{value:>10.2f}" if isinstance(value, float) else f"{key:<26}{value!s:>10}")
    ratio = result["robot_server_p99_ms"] / max(result["human_server_p99_ms"], 1e-9)
    print(f"robot vs participant-driven steps, p99 server time: {ratio:.1f}x")
    ok = result["robot_server_p99_ms"] <= 5.0
    verdict = (
        "not claimed: load average > 3" if result["load_max"] > 3.0 else ("OK" if ok else "MISSED")
    )
    print(
        f"target p99 server time per robot step <= 5 ms (10 sessions, fast), median of runs: "
        f"{result['robot_server_p99_ms']:.2f} ms {verdict}"
    )
