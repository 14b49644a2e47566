"""Reload storms: every participant's page asks one web server at the same instant.

What "resume everyone" on the dashboard or a class starting together does: each of N
participants has `k` tabs or requests in flight, all sent at once: `GET
/api/participant/state` (a read-write unit of work: on SQLite it takes the one write lock)
and `GET /api/participant/teleop/preview` (read-only; it draws the next pile). Per burst
size it reports the answers' p50 / p99 and the failures (an answer other than 200, or a
dropped connection), and the same burst against the same-stack echo (`GET /api/echo` on
FastAPI + uvicorn under the product's configuration, a sync route like the product's),
interleaved, medians over repeats, with the load average.

    python benchmarks/bench_ws.py --burst [--repeats R]

Target: no failure at any size. Before the gate (`api.deps.gate_size`), requests waiting
for the write lock or a pooled connection filled the thread pool and the holders got no
thread for their next hop until a timeout: measured on this 2-core machine (load 1.0),
the code before it failed 58 of 60, 107 of 120 and 239 of 240 state requests (one
repeat); with it none of either route at 30-240 (three repeats, p99 0.2-1.5 s, 3-8x the
echo's).
"""

from __future__ import annotations

import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from bench_ws import free_port, make_study, pct, to_teleop
from ws_scaling import start_process

SIZES = ((10, 3), (20, 3), (40, 3), (40, 6))  # (participants, requests each)
PATHS = ("/api/participant/state", "/api/participant/teleop/preview")
TIMEOUT_S = 30.0


async def _burst(base: str, tokens: list[str], each: int, path: str) -> tuple[list[float], int]:
    """Open every link (untimed), then send every request at once; latencies and failures."""
    clients = [httpx.AsyncClient(base_url=base, timeout=TIMEOUT_S) for _ in tokens]
    try:
        for client, token in zip(clients, tokens, strict=True):
            if token:
                await to_teleop(client, token)  # untimed: the link, and consent if asked

        async def one(client: httpx.AsyncClient) -> float | None:
            began = time.perf_counter()
            try:
                r = await client.get(path)
            except httpx.HTTPError:
                return None
            return (time.perf_counter() - began) * 1e3 if r.status_code == 200 else None

        answers = await asyncio.gather(*(one(c) for c in clients for _ in range(each)))
    finally:
        await asyncio.gather(*(c.aclose() for c in clients))
    ok = [a for a in answers if a is not None]
    return ok, len(answers) - len(ok)


def run(args: Any) -> None:
    repeats = args.repeats or 3
    load_before = os.getloadavg()[0]
    most = max(n for n, _ in SIZES)
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        db_url = f"sqlite:///{tmp / 'burst.sqlite3'}"
        print("setting up the study...", file=sys.stderr)
        tokens, _ = make_study(db_url, most, control_hz=30, demos=0)
        env = {
            **os.environ,
            "LFD_DATABASE_URL": db_url,
            "LFD_LOG_LEVEL": "warning",
            "LFD_POLICY_DIR": str(tmp / "policies"),
        }
        port, echo_port = free_port(), free_port()
        here = Path(__file__).resolve().parent
        procs = [
            start_process(
                [sys.executable, "-m", "lfd_study.cli.main", "serve", "--port", str(port),
                 "--no-worker"],
                env, tmp / "server.log", f"http://127.0.0.1:{port}/healthz",
            ),
            start_process(
                [sys.executable, str(here / "ws_scaling.py"), "--echo-server", str(echo_port)],
                env, tmp / "echo.log", f"http://127.0.0.1:{echo_port}/api/echo",
            ),
        ]  # fmt: skip
        try:
            for path in PATHS:
                for n, each in SIZES:
                    echo_p99, page_p50, page_p99, failures = [], [], [], 0
                    for r in range(repeats):
                        print(f"{path}: {n} x {each}, repeat {r + 1}", file=sys.stderr)
                        echo, _ = asyncio.run(
                            _burst(f"http://127.0.0.1:{echo_port}", [""] * n, each, "/api/echo")
                        )
                        page, failed = asyncio.run(
                            _burst(f"http://127.0.0.1:{port}", tokens[:n], each, path)
                        )
                        echo_p99.append(pct(echo, 99))
                        page_p50.append(pct(page, 50))
                        page_p99.append(pct(page, 99))
                        failures += failed
                    rows.append((path.rsplit("/", 1)[-1], n * each, statistics.median(echo_p99),
                                 statistics.median(page_p50), statistics.median(page_p99),
                                 failures))  # fmt: skip
        finally:
            for proc in procs:
                proc.terminate()
                proc.wait(timeout=30)
    print(
        f"reload storms on one web server; {repeats} interleaved repeat(s), medians; ms; "
        f"load average (1 min) {load_before:.2f} before, {os.getloadavg()[0]:.2f} after; "
        f"{os.cpu_count()} CPUs"
    )
    print(f"{'route':<9}{'requests':>9}{'echo p99':>10}{'p50':>8}{'p99':>8}{'p99 x':>7}"
          f"{'failed':>8}")  # fmt: skip
    for route, count, e99, p50, p99, failed in rows:
        print(f"{route:<9}{count:>9}{e99:>10.1f}{p50:>8.1f}{p99:>8.1f}{p99 / e99:>7.1f}{failed:>8}")
    worst = sum(r[-1] for r in rows)
    print(f"target: no failure at any size: {worst} failed {'OK' if worst == 0 else 'MISSED'}")
