"""`bench_ws.py --scaling`: teleoperation at 1-40 sessions and 10/30 Hz against an echo.

For each control rate (10 and 30 Hz) and session count (1, 10, 20, 40; `--quick`: 1 and
40 at 30 Hz), interleaved `--repeats` times:

1. **echo** — the same stack (FastAPI + uvicorn with the product's configuration, in its
   own process) answering each command with a binary message of a frame's size, driven
   by the same clients at the same rate and concurrency: what the network stack, the
   interpreter and this machine cost before any teleoperation;
2. **teleop** — `lfd-study serve` (its own process, SQLite WAL+FULL, group commit)
   driven through the real protocol: links, consent, `start`, one command per tick,
   episodes of 100 steps back to back; between two episodes each client makes the
   requests the participant's page makes after "Continue" (`GET /api/participant/state`,
   then the next pile's `GET /api/participant/teleop/preview`, awaited as the page shows
   the pile before Begin), with no think time.

Reported per configuration (medians over repeats): round trip p50/p99 of both and the
ratio of the p99s; the slowest session's rate (frame-to-frame within episodes);
`start` -> first frame of a new episode (the one after an `end`; a session's first start
resumes the episode the previous run left, which is not what a participant's next
demonstration costs) and last frame -> `end` p50/p99, the next demonstration's page
(those two requests) p50/p99, and all three together: an episode's last frame to the next
one's first, the wait between two demonstrations (a change may move time from the end to
the start; this says whether the participant waits less). The server's RSS is
read from /proc: idle (started, no session yet), after each run, and after every session
has ended and its abandoned episode was evicted (the server runs with
LFD_LIVE_EPISODE_TTL_S=5 so the eviction falls inside the benchmark; the default is 600 s).
Beside the sessions, a probe samples the clients' own event-loop lag (how far a 2-ms sleep
overruns in this process): a round trip's tail that this lag does not explain is the
server's. A page request sent on a keep-alive connection the server was closing (it
idles about an episode's length) is sent again once, as a browser does, and counted.

`--arrivals spread` shifts session i's first episode by i/n of an episode's length (its
first command waits that long), so that the sessions' episodes end, and their next ones
start, spread over time, as a study's participants who did not all begin in the same
second; every session's measurement then begins one episode's length later, so that all
of them are measured over the same window. The default, `together`, starts every session's
episodes in the same tick, and no think time between them keeps them in step: forty
episode ends, eighty page requests and forty starts queue on the one writer at once, every
3.3 s at 30 Hz. Both are reported; the targets were set on `together`.

`--servers N` runs N `lfd-study serve` processes on one SQLite file (and N echo processes),
the topology of `docker/compose.yaml` on one host: session i keeps to server i mod N, as
the proxy's sticky routing keeps a participant to one server (`docker/nginx.conf`). A
server's database work then runs beside its own event loop, not the other's; the writer
lock (`db.writer_lock`) hands the file from one server's writer to the other's. The RSS
figures are the first server's (it holds every N-th session).

Targets (issue 14): at 40 sessions and 30 Hz p99 round trip <= 2x the echo's p99 and every
session >= 29 Hz; start -> first frame p99 <= 100 ms; RSS after sessions within 20 MB of
idle; idle RSS <= 200 MB. The load average is printed: a verdict at load > 3 is not one.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from websockets.asyncio.client import connect as ws_connect

from bench_ws import KEYBOARD, free_port, make_study, pct, teleop_socket, to_teleop
from lfd_study.api.ws.protocol import decode_frame

FRAME_BYTES = 92  # a frame of the bench protocol's scene (bench_ws.py prints "frame B")
EVICTION_TTL_S = 5


@dataclass
class Samples:
    rtt: list[float] = field(default_factory=list)
    start: list[float] = field(default_factory=list)
    end: list[float] = field(default_factory=list)
    rates: list[float] = field(default_factory=list)
    page: list[float] = field(default_factory=list)
    #: An episode's last frame to the next one's first: its end, the page and the start,
    #: what a participant waits between two demonstrations (with no think time here).
    between: list[float] = field(default_factory=list)
    #: The client process's own event-loop lag (ms a 2-ms sleep overran), sampled throughout:
    #: the share of a round trip's tail that is the load generator's, not the server's.
    lag: list[float] = field(default_factory=list)


@dataclass
class Row:
    hz: int
    sessions: int
    echo_p50: float
    echo_p99: float
    teleop_p50: float
    teleop_p99: float
    ratio_p99: float
    slowest_hz: float
    start_p50: float
    start_p99: float
    end_p50: float
    end_p99: float
    page_p50: float
    page_p99: float
    between_p50: float
    between_p99: float
    rss_mb_after: float
    steps: int
    echo_lag_p99: float
    teleop_lag_p99: float


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def children_rss_mb(pid: int) -> float:
    """The RSS of the server's child processes (its pile helper: `sim.pile_draws`), which
    the targets' figure (the web process's own RSS) leaves out; printed beside it."""
    children = [
        int(c) for task in Path(f"/proc/{pid}/task").iterdir()
        for c in (task / "children").read_text().split()
    ]  # fmt: skip
    return sum(rss_mb(c) for c in children)


# ------------------------------------------------------------------------ the echo server


def serve_echo(port: int) -> None:
    """The same-stack echo: FastAPI + uvicorn under the product's configuration."""
    import uvicorn

    from lfd_study.api.serving import uvicorn_config
    from lfd_study.api.settings import ApiSettings

    app = FastAPI()
    reply = bytes(FRAME_BYTES)

    @app.get("/api/echo")
    def echo_http() -> dict[str, str]:  # sync, as the product's routes: the same thread pool
        return {"ok": "yes"}

    @app.websocket("/ws/echo")
    async def echo(ws: WebSocket) -> None:
        await ws.accept()
        try:
            while True:
                await ws.receive_text()
                await ws.send_bytes(reply)
        except WebSocketDisconnect:
            return

    settings = ApiSettings()
    config = uvicorn_config(app, settings, "127.0.0.1", port, log_level="warning")
    uvicorn.Server(config).run()


def start_process(
    args: list[str], env: dict[str, str], log: Path, probe: str
) -> subprocess.Popen[bytes]:
    out = log.open("wb")
    proc = subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(probe, timeout=1).status_code < 500:
                return proc
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{args} did not start:\n{log.read_text()[-3000:]}")
        time.sleep(0.1)


# ------------------------------------------------------------------------------- clients


async def echo_session(port: int, hz: int, seconds: float, out: Samples) -> None:
    period = 1.0 / hz
    async with ws_connect(f"ws://127.0.0.1:{port}/ws/echo", max_size=2**20) as ws:
        warm_until = time.perf_counter() + 1.0
        stop = warm_until + seconds
        tick = time.perf_counter()
        steps = 0
        first = last = 0.0
        while time.perf_counter() < stop:
            tick += period
            await asyncio.sleep(max(0.0, tick - time.perf_counter()))
            sent = time.perf_counter()
            await ws.send(
                '{"op":"command","episode":1,"trajectory_id":1,"t":0,"u":[0.1,1.0],"raw":[0.1,1.0]}'
            )
            await ws.recv()
            now = time.perf_counter()
            if sent >= warm_until:
                out.rtt.append((now - sent) * 1e3)
                first = first or now
                last = now
                steps += 1
        if steps > 1:
            out.rates.append((steps - 1) / (last - first))


#: Page requests sent again because the server had closed their idle keep-alive connection
#: as they were sent (uvicorn closes one after 5 s, about an episode's length here); a
#: browser resends such an idempotent GET by itself, httpx does not. Printed with the run.
RESENT: list[str] = []


async def _get(client: httpx.AsyncClient, path: str) -> httpx.Response:
    try:
        return await client.get(path)
    except httpx.RemoteProtocolError:
        RESENT.append(path)
        return await client.get(path)


async def next_page(client: httpx.AsyncClient) -> None:
    """What the participant's page asks for after "Continue": the task, then the next pile's
    preview (the page shows it before Begin; a refusal, when the phase moved on, is shown
    as no preview)."""
    (await _get(client, "/api/participant/state")).raise_for_status()
    await _get(client, "/api/participant/teleop/preview")


async def teleop_session(
    base: str, token: str, seconds: float, out: Samples, phase: float | None = None
) -> None:
    """One participant; `phase` (in [0, 1), `--arrivals spread`): how far into an episode's
    length this session's first episode is shifted (None: in step with the others)."""
    async with httpx.AsyncClient(base_url=base, timeout=30) as client:
        await to_teleop(client, token)
        await _teleop_episodes(client, base, token, seconds, out, phase)


async def _teleop_episodes(
    client: httpx.AsyncClient,
    base: str,
    token: str,
    seconds: float,
    out: Samples,
    phase: float | None,
) -> None:
    async with teleop_socket(base, token) as ws:
        warm_until = time.perf_counter() + 1.0
        stop = warm_until + seconds
        steps, active = 0, 0.0
        fresh = False  # the first start resumes the episode an earlier run left
        last_frame = 0.0  # the previous episode's
        while time.perf_counter() < stop:
            if fresh:
                shown = time.perf_counter()
                await next_page(client)
                if shown >= warm_until:
                    out.page.append((time.perf_counter() - shown) * 1e3)
            asked = time.perf_counter()
            await ws.send(json.dumps({"op": "start", "v": 1, "input": KEYBOARD}))
            episode: dict[str, Any] = {}
            while True:
                msg = await ws.recv()
                if isinstance(msg, bytes):
                    t = decode_frame(msg).t
                    break
                data = json.loads(msg)
                if data["op"] == "episode":
                    episode = data
            began = tick = time.perf_counter()
            if fresh and asked >= warm_until:
                out.start.append((began - asked) * 1e3)
            if fresh and last_frame >= warm_until:
                out.between.append((began - last_frame) * 1e3)
            period = 1.0 / episode["rate_hz"]
            if phase is not None:  # once: this session's place in the spread
                length = episode["horizon"] * period
                await asyncio.sleep(phase * length)
                warm_until += length  # every session measured over the same window
                stop += length
                began = tick = time.perf_counter()
                phase = None
            done = t >= episode["horizon"]
            n = 0
            prev = began
            while not done and time.perf_counter() < stop:
                tick += period
                await asyncio.sleep(max(0.0, tick - time.perf_counter()))
                u = [float(np.sin(t / 5.0)) * 0.8, 1.0]
                sent = time.perf_counter()
                await ws.send(json.dumps({
                    "op": "command", "episode": episode["episode"],
                    "trajectory_id": episode["trajectory_id"], "t": t, "u": u, "raw": u,
                }))  # fmt: skip
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        frame = decode_frame(msg)
                        if frame.t == t + 1:
                            break
                    elif json.loads(msg)["op"] == "error":
                        raise RuntimeError(msg)
                got = time.perf_counter()
                if sent >= warm_until:
                    out.rtt.append((got - sent) * 1e3)
                if n > 0 and prev >= warm_until:  # frame to frame within an episode
                    steps += 1
                    active += got - prev
                t, done, n, prev = frame.t, frame.done, n + 1, got
            last_frame = time.perf_counter()
            if done:
                while True:  # `end`: the episode's last steps committed, the trajectory closed
                    msg = await ws.recv()
                    if isinstance(msg, str) and json.loads(msg)["op"] == "end":
                        break
                if last_frame >= warm_until:
                    out.end.append((time.perf_counter() - last_frame) * 1e3)
                fresh = True
        if active > 0:
            out.rates.append(steps / active)


# ---------------------------------------------------------------------------------- main


def run(args: Any) -> None:
    rates = [30] if args.quick else [10, 30]
    counts = [1, 40] if args.quick else [1, 10, 20, 40]
    seconds = args.seconds if args.seconds is not None else (8.0 if args.quick else 12.0)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    load_before = os.getloadavg()[0]
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        print("setting up the studies...", file=sys.stderr)
        tokens: dict[int, list[str]] = {}
        db_url = f"sqlite:///{tmp / 'bench.sqlite3'}"
        for hz in rates:
            tokens[hz], _ = make_study(db_url, max(counts), control_hz=hz, demos=0)
        env = {
            **os.environ,
            "LFD_DATABASE_URL": db_url,
            "LFD_LOG_LEVEL": "warning",
            "LFD_POLICY_DIR": str(tmp / "policies"),
            "LFD_LIVE_EPISODE_TTL_S": str(EVICTION_TTL_S),
        }
        ports = [free_port() for _ in range(args.servers)]
        echo_ports = [free_port() for _ in range(args.servers)]
        procs = [
            start_process(
                [sys.executable, "-m", "lfd_study.cli.main", "serve", "--port", str(p),
                 "--no-worker"],
                env, tmp / f"server{p}.log", f"http://127.0.0.1:{p}/healthz",
            )
            for p in ports
        ] + [
            start_process(
                [sys.executable, str(Path(__file__).resolve()), "--echo-server", str(p)],
                env, tmp / f"echo{p}.log", f"http://127.0.0.1:{p}/docs",
            )
            for p in echo_ports
        ]  # fmt: skip
        server = procs[0]  # its RSS is reported: it holds every `--servers`-th session
        bases = [f"http://127.0.0.1:{p}" for p in ports]
        try:
            time.sleep(1.0)
            idle = rss_mb(server.pid)
            helper_idle = children_rss_mb(server.pid)
            for hz in rates:
                for n in counts:
                    echoes: list[Samples] = []
                    teleops: list[Samples] = []
                    for r in range(repeats):
                        print(f"{hz} Hz, {n} sessions, repeat {r + 1}: echo...", file=sys.stderr)
                        e = Samples()
                        asyncio.run(_gather(e, (
                            echo_session(echo_ports[i % args.servers], hz, seconds, e)
                            for i in range(n)
                        )))  # fmt: skip
                        echoes.append(e)
                        print(f"{hz} Hz, {n} sessions, repeat {r + 1}: teleop...", file=sys.stderr)
                        s = Samples()
                        asyncio.run(_gather(s, (  # session i stays on server i mod N, as the
                            teleop_session(bases[i % args.servers], token, seconds, s,
                                           i / n if args.arrivals == "spread" else None)
                            for i, token in enumerate(tokens[hz][:n])  # proxy's sticky routing
                        )))  # fmt: skip
                        teleops.append(s)
                    rows.append(_row(hz, n, echoes, teleops, rss_mb(server.pid)))
            server_side = scrape(bases[0])
            time.sleep(EVICTION_TTL_S + 3.0)
            after = rss_mb(server.pid)
            helper_after = children_rss_mb(server.pid)
        except BaseException:  # say what the servers said before their logs are deleted
            for log in sorted(tmp.glob("server*.log")):
                sys.stderr.write(f"--- the end of {log.name}:\n{log.read_text()[-4000:]}\n")
            raise
        finally:
            for proc in procs:
                proc.terminate()
                proc.wait(timeout=20)
    load_after = os.getloadavg()[0]
    report(
        rows, (idle, after), (helper_idle, helper_after), (load_before, load_after), repeats,
        seconds, args.servers, args.arrivals, args.json,
    )  # fmt: skip
    if not args.json:
        print("server side, whole run (/metrics):", server_side)
        print(f"page requests resent after the server closed an idle keep-alive connection "
              f"under them: {len(RESENT)}")  # fmt: skip


def scrape(base: str) -> str:
    """The server's own histograms over the whole run: p50/p99 ms and counts."""
    from prometheus_client.parser import text_string_to_metric_families

    from lfd_study.api.metrics import quantiles_from_buckets

    text = httpx.get(f"{base}/metrics", timeout=10).text
    parts = []
    for family in text_string_to_metric_families(text):
        if family.type != "histogram" or not family.name.startswith("lfd_"):
            continue
        series: dict[str, list[tuple[float, float]]] = {}  # one per label set (a lane)
        for s in family.samples:
            if s.name.endswith("_bucket"):
                label = ",".join(v for k, v in sorted(s.labels.items()) if k != "le")
                series.setdefault(label, []).append((float(s.labels["le"]), s.value))
        for label, buckets in series.items():
            q = quantiles_from_buckets(buckets)
            if q.count and q.p50 is not None and q.p99 is not None:
                name = family.name.removeprefix("lfd_").removesuffix("_seconds")
                name += f"{{{label}}}" if label else ""
                parts.append(
                    f"{name} p50 {q.p50 * 1e3:.1f} / p99 {q.p99 * 1e3:.1f} ms (n={q.count})"
                )
    return "; ".join(parts)


async def _gather(out: Samples, coros: Any) -> None:
    """Run the sessions, and beside them a probe of this process's event-loop lag."""
    probe = asyncio.create_task(_probe_lag(out.lag))
    try:
        await asyncio.gather(*coros)
    finally:
        probe.cancel()


async def _probe_lag(out: list[float], period: float = 0.002) -> None:
    await asyncio.sleep(1.0)  # the sessions' warm-up
    while True:
        asked = time.perf_counter()
        await asyncio.sleep(period)
        out.append((time.perf_counter() - asked - period) * 1e3)


def _row(hz: int, n: int, echoes: list[Samples], teleops: list[Samples], rss: float) -> Row:
    def med(runs: list[Samples], key: str, q: float) -> float:
        return statistics.median(pct(getattr(s, key), q) for s in runs)

    return Row(
        hz=hz,
        sessions=n,
        echo_p50=med(echoes, "rtt", 50),
        echo_p99=med(echoes, "rtt", 99),
        teleop_p50=med(teleops, "rtt", 50),
        teleop_p99=med(teleops, "rtt", 99),
        ratio_p99=statistics.median(
            pct(t.rtt, 99) / pct(e.rtt, 99) for t, e in zip(teleops, echoes, strict=True)
        ),
        slowest_hz=statistics.median(min(s.rates) if s.rates else float("nan") for s in teleops),
        start_p50=med(teleops, "start", 50),
        start_p99=med(teleops, "start", 99),
        end_p50=med(teleops, "end", 50),
        end_p99=med(teleops, "end", 99),
        page_p50=med(teleops, "page", 50),
        page_p99=med(teleops, "page", 99),
        between_p50=med(teleops, "between", 50),
        between_p99=med(teleops, "between", 99),
        rss_mb_after=rss,
        steps=sum(len(s.rtt) for s in teleops),
        echo_lag_p99=med(echoes, "lag", 99),
        teleop_lag_p99=med(teleops, "lag", 99),
    )


def report(
    rows: list[Row], rss: tuple[float, float], helper_rss: tuple[float, float],
    load: tuple[float, float], repeats: int, seconds: float, servers: int, arrivals: str,
    as_json: bool,
) -> None:  # fmt: skip
    (idle, after), (load_before, load_after) = rss, load
    if as_json:
        print(json.dumps({
            "rows": [asdict(r) for r in rows], "rss_idle_mb": idle, "rss_after_mb": after,
            "helper_rss_idle_mb": helper_rss[0], "helper_rss_after_mb": helper_rss[1],
            "load_before": load_before, "load_after": load_after, "cpus": os.cpu_count(),
            "repeats": repeats, "seconds": seconds, "servers": servers, "arrivals": arrivals,
        }, indent=1))  # fmt: skip
        return
    print(
        f"teleop scaling vs a same-stack echo; {repeats} interleaved repeat(s) of {seconds:.0f} s "
        f"per configuration, medians; milliseconds; {servers} web server(s) on one SQLite file; "
        f"episodes {'in step' if arrivals == 'together' else 'spread over an episode'} "
        f"(--arrivals {arrivals})"
    )
    print(f"load average (1 min): {load_before:.2f} before, {load_after:.2f} after; "
          f"{os.cpu_count()} CPUs")  # fmt: skip
    print(
        f"{'Hz':>3}{'n':>4}{'echo p50':>9}{'p99':>7}{'teleop p50':>11}{'p99':>7}{'p99 x':>7}"
        f"{'slowest Hz':>11}{'start p50':>10}{'p99':>7}{'end p50':>8}{'p99':>7}{'RSS MB':>8}"
    )
    for r in rows:
        print(
            f"{r.hz:>3}{r.sessions:>4}{r.echo_p50:>9.1f}{r.echo_p99:>7.1f}{r.teleop_p50:>11.1f}"
            f"{r.teleop_p99:>7.1f}{r.ratio_p99:>7.2f}{r.slowest_hz:>11.1f}{r.start_p50:>10.1f}"
            f"{r.start_p99:>7.1f}{r.end_p50:>8.1f}{r.end_p99:>7.1f}{r.rss_mb_after:>8.0f}"
        )
    for r in rows:
        print(f"{r.hz} Hz x {r.sessions}: the next demonstration's page (GET state + preview) "
              f"p50 {r.page_p50:.1f} / p99 {r.page_p99:.1f} ms")  # fmt: skip
    for r in rows:
        print(f"{r.hz} Hz x {r.sessions}: between two demonstrations (the last frame to the "
              f"next one's first: end, page, start) p50 {r.between_p50:.1f} / p99 "
              f"{r.between_p99:.1f} ms")  # fmt: skip
    for r in rows:
        print(f"{r.hz} Hz x {r.sessions}: the clients' own event-loop lag p99 (ms a 2-ms sleep "
              f"overran) echo {r.echo_lag_p99:.1f}, teleop {r.teleop_lag_p99:.1f}")  # fmt: skip
    print(f"RSS: idle {idle:.0f} MB; after every session ended and its episode was evicted "
          f"{after:.0f} MB; the server's pile helper beside it {helper_rss[0]:.0f} MB idle, "
          f"{helper_rss[1]:.0f} MB after")  # fmt: skip
    verdict = {True: "OK", False: "MISSED"}
    note = "" if max(load_before, load_after) <= 3 else "  (load > 3: not a verdict)"
    top = [r for r in rows if r.hz == 30 and r.sessions == 40]
    if top:
        t = top[0]
        print(f"target 40 x 30 Hz p99 RTT <= 2x echo p99: {t.ratio_p99:.2f}x "
              f"{verdict[t.ratio_p99 <= 2]}{note}")  # fmt: skip
        print(f"target 40 x 30 Hz every session >= 29 Hz: slowest {t.slowest_hz:.1f} Hz "
              f"{verdict[t.slowest_hz >= 29]}{note}")  # fmt: skip
        print(f"target start -> first frame p99 <= 100 ms (40 x 30 Hz): {t.start_p99:.1f} ms "
              f"{verdict[t.start_p99 <= 100]}{note}")  # fmt: skip
    print(f"target RSS after within 20 MB of idle: {after - idle:+.0f} MB "
          f"{verdict[abs(after - idle) <= 20]}")  # fmt: skip
    print(f"target idle RSS <= 200 MB: {idle:.0f} MB {verdict[idle <= 200]}")


if __name__ == "__main__" and sys.argv[1:2] == ["--echo-server"]:
    serve_echo(int(sys.argv[2]))
