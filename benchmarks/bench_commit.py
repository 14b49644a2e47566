"""Durable step commits: the product's write path at N live sessions against raw sqlite3.

On one temporary SQLite store (WAL, ``synchronous=FULL``), N "sessions" (asyncio tasks,
default 40) each hand batches of K steps (default 6: 0.2 s at 30 Hz) to the product's
:class:`~lfd_study.api.ws.group_commit.GroupCommitter` over the web process's database
lanes — validation, the take-over fence, SQLAlchemy, everything a teleop socket's steps go
through — and wait for each acknowledgement (= the commit) before sending the next, as sockets do.
The committer runs back to back (no tick), so the figure is the path's capacity, under the
web server's GIL switch interval (`SWITCH_INTERVAL_S`).

Each session's steps carry the states of a real episode (the arm pushing into its pile from
the session's initial state, objects moving), not one state repeated: the product's state
encoder keeps what did not change since the step before, so a frozen scene would flatter it.

Two baselines, measured in the same run and interleaved with it: plain ``sqlite3`` with
the same pragmas inserting the same rows (already serialised: state JSON, digest) into the
same table with ``executemany``,

- **one transaction per session batch**: what each socket committing its own batches
  costs at the disk's fsync rate — the baseline of issue 14's measurement ("`record()`
  sustains 114–128 transactions/s, 0.36–0.50 of raw sqlite3 on the same rows") and of its
  target: product steps/s >= 0.8x this;
- **the product's own groups** (one transaction per group of the same size as the
  product's, averaged): the ceiling, what grouping could give if serialising the states,
  validating and the ORM cost nothing. The product's distance from it is its CPU per step.

    python benchmarks/bench_commit.py [--sessions N] [--batch K] [--seconds S]
        [--repeats R] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import sqlite3
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker
from uvicorn.loops.auto import auto_loop_factory

from lfd_study.api.serving import SWITCH_INTERVAL_S
from lfd_study.api.ws.group_commit import GroupCommitter
from lfd_study.api.ws.records import StepRecord
from lfd_study.db import lanes as lanes_module
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.db.migrate import upgrade
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.kernel.audit import canonical_json, sha256_hex
from lfd_study.study.protocol import parse_protocol
from lfd_study.study.sessions import claim_live_session
from lfd_study.study.teleop import start_trajectory

PROTOCOL = """
name: bench_commit
version: "1"
title: "commit benchmark"
settings: {control_hz: 30, horizon: 2000, allow_hc_redo: false, max_hc_attempts: 1}
phases:
  - {kind: consent, id: consent, version: "c1", text: "benchmark"}
  - {kind: hc_demos, id: demos, n: 10}
"""
MAPPING = {"rotation": "a", "extension": "b"}


def raw_input(t: int) -> dict[str, object]:
    """Step t's raw input as a socket records it: a new dict per step, the stick's values
    changing (`command_step`)."""
    return {
        "device": "gamepad",
        "id": "bench",
        "mapping": MAPPING,
        "values": [0.4 + (t % 7) / 100, 1.0 - (t % 5) / 100],
    }


@dataclass
class Run:
    path: str
    steps: int
    seconds: float
    commits: int
    #: CPU seconds the whole process used (all threads; the product's includes its clients).
    cpu_seconds: float = float("nan")

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds

    @property
    def steps_per_commit(self) -> float:
        return self.steps / self.commits if self.commits else float("nan")


def loadavg() -> float:
    return os.getloadavg()[0]


EPISODE_STEPS = 300
CONTROL = (0.4, 1.0)


def episode_states(initial: SceneState) -> list[SceneState]:
    """The states of pushing `CONTROL` for `EPISODE_STEPS` steps from `initial`: the arm
    sweeps into the pile and objects move, as in a participant's demonstration."""
    world = SingulationWorld(WorldConfig())
    world.reset_to(initial)
    states = []
    for _ in range(EPISODE_STEPS):
        states.append(world.state())
        world.step(CONTROL)
    return states


Sessions = list[tuple[int, int, int, list[SceneState]]]


def recording_trajectories(factory: sessionmaker[Session], study_id: int, n: int) -> Sessions:
    """`n` fresh participants, each with a trajectory recording (2000 steps of room) and the
    states its steps will carry (step t: state t mod `EPISODE_STEPS`)."""
    with unit_of_work(factory) as s:
        ids = [e.participant_id for e in enrol(s, study_id, n)]
    out = []
    for pid in ids:
        with unit_of_work(factory) as s:
            give_consent(s, pid, 0, "c1")
            info = start_trajectory(s, pid, 1)
            sid = claim_live_session(s, pid).session_id
        initial = SceneState.from_json(info.initial_state)
        out.append((pid, sid, info.trajectory_id, episode_states(initial)))
    return out


def product_run(
    factory: sessionmaker[Session],
    sessions: Sessions,
    batch: int,
    seconds: float,
) -> Run:
    # The web server runs its database threads nicer than its event loop; here nothing else
    # runs, and the raw baseline runs at normal priority: the same priority for both.
    lanes_module.DB_THREAD_NICENESS = 0
    # The web server's GIL switch interval (`lfd-study serve` sets it): the write path's
    # threads hand the interpreter over as often as they do in the server. The raw
    # baselines run one thread and are not affected by it.
    previous_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    lanes = DatabaseLanes(single_writer=True)
    commits = 0
    stored = 0

    def observe(_s: float, steps: int, _b: int) -> None:
        nonlocal commits, stored
        commits += 1
        stored += steps

    async def one(
        committer: GroupCommitter, pid: int, sid: int, tid: int, states: list[SceneState]
    ) -> None:
        t = 0
        stop = time.perf_counter() + seconds
        while time.perf_counter() < stop and t + batch <= 2000:
            now = dt.datetime.now(dt.UTC)
            steps = [
                StepRecord(t + i, states[(t + i) % len(states)], CONTROL, raw_input(t + i), now)
                for i in range(batch)
            ]
            await committer.record(pid, sid, tid, steps)
            t += batch

    cpu = time.process_time()

    async def main() -> float:
        committer = GroupCommitter(
            factory, lanes.bulk, lanes.prepare, lanes.interactive, 0.0, observe
        )
        committer.start()
        began = time.perf_counter()
        await asyncio.gather(*(one(committer, p, sid, t, s) for p, sid, t, s in sessions))
        took = time.perf_counter() - began
        await committer.stop()
        return took

    try:
        # The server's event loop: uvicorn's loop="auto" (uvloop where it is installed).
        with asyncio.Runner(loop_factory=auto_loop_factory()) as runner:
            took = runner.run(main())
    finally:
        lanes.shutdown()
        sys.setswitchinterval(previous_interval)
    return Run("product (group commit)", stored, took, commits, time.process_time() - cpu)


def raw_rows(sessions: Sessions, batch: int, per_session: int) -> list[list[tuple[object, ...]]]:
    """Per session, its rows already serialised as the product would store them."""
    now = dt.datetime.now(dt.UTC).replace(tzinfo=None).isoformat(sep=" ")
    out: list[list[tuple[object, ...]]] = []
    for _, _, tid, states in sessions:
        texts = [canonical_json(state.to_dict()) for state in states]
        rows: list[tuple[object, ...]] = []
        for t in range(per_session):
            raw = raw_input(t)
            digest = sha256_hex(canonical_json([texts[t % len(texts)], *CONTROL, "human", raw]))
            stored_raw = json.dumps(raw, sort_keys=True)  # what the product stores
            row = (tid, t, texts[t % len(texts)], *CONTROL, stored_raw, "human", None)
            rows.append((*row, now, now, digest))
        out.append(rows)
    return out


def raw_run(
    db_path: Path,
    sessions: Sessions,
    batch: int,
    per_session: int,
    group_size: int,
    label: str,
) -> Run:
    """Insert each session's rows in batches of `batch`, `group_size` batches a transaction."""
    rows = raw_rows(sessions, batch, per_session)
    conn = sqlite3.connect(db_path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = FULL")
    conn.execute("PRAGMA foreign_keys = ON")
    sql = (
        "INSERT INTO steps (trajectory_id, t, state, control_rotation, control_extension,"
        " raw_input, driver, client_time, server_time, recorded_at, payload_sha256)"
        " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
    )
    # Batches in the order sockets would hand them in: round robin over the sessions.
    batches = [
        session_rows[i : i + batch] for i in range(0, per_session, batch) for session_rows in rows
    ]
    commits = 0
    cpu = time.process_time()
    began = time.perf_counter()
    for g in range(0, len(batches), group_size):
        conn.execute("BEGIN IMMEDIATE")
        for b in batches[g : g + group_size]:
            conn.executemany(sql, b)
        conn.execute("COMMIT")
        commits += 1
    took = time.perf_counter() - began
    conn.close()
    return Run(label, sum(len(b) for b in batches), took, commits, time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sessions", type=int, default=40)
    parser.add_argument("--batch", type=int, default=6, help="steps per session batch")
    parser.add_argument("--seconds", type=float, default=5.0, help="per product run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="1 repeat of 2 s")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.seconds = 1, 2.0
    load_before = loadavg()
    product: list[Run] = []
    grouped: list[Run] = []
    per_batch: list[Run] = []
    with tempfile.TemporaryDirectory() as tmp:
        db_path = Path(tmp) / "bench.sqlite3"
        url = f"sqlite:///{db_path}"
        upgrade(url)
        engine = make_engine(url)
        factory = make_session_factory(engine)
        protocol = parse_protocol(PROTOCOL, "bench_commit.yaml")
        with unit_of_work(factory) as s:
            study = create_study(s, protocol, PROTOCOL)
            s.flush()
            study_id = study.id
        for r in range(args.repeats):
            print(f"repeat {r + 1}/{args.repeats}...", file=sys.stderr)
            sessions = recording_trajectories(factory, study_id, args.sessions)
            run = product_run(factory, sessions, args.batch, args.seconds)
            product.append(run)
            per_session = max(args.batch, run.steps // args.sessions // args.batch * args.batch)
            group = max(1, round(run.steps_per_commit / args.batch))
            sessions = recording_trajectories(factory, study_id, args.sessions)
            grouped.append(
                raw_run(
                    db_path, sessions, args.batch, per_session, group, "raw sqlite3, same groups"
                )
            )
            sessions = recording_trajectories(factory, study_id, args.sessions)
            short = max(args.batch, per_session // 4 // args.batch * args.batch)
            per_batch.append(
                raw_run(db_path, sessions, args.batch, short, 1, "raw sqlite3, one tx per batch")
            )
        engine.dispose()
    load_after = loadavg()

    def med(runs: list[Run]) -> float:
        return statistics.median(r.steps_per_s for r in runs)

    ratio = statistics.median(
        p.steps_per_s / b.steps_per_s for p, b in zip(product, per_batch, strict=True)
    )
    ceiling = statistics.median(
        p.steps_per_s / g.steps_per_s for p, g in zip(product, grouped, strict=True)
    )
    summary = {
        "sessions": args.sessions,
        "batch_steps": args.batch,
        "repeats": args.repeats,
        "load_before": load_before,
        "load_after": load_after,
        "cpus": os.cpu_count(),
        "product_steps_per_s": med(product),
        "product_steps_per_commit": statistics.median(r.steps_per_commit for r in product),
        "raw_same_groups_steps_per_s": med(grouped),
        "raw_one_tx_per_batch_steps_per_s": med(per_batch),
        "ratio_product_vs_raw_one_tx_per_batch": ratio,
        "ratio_product_vs_raw_same_groups": ceiling,
        "raw_transactions_per_s": statistics.median(r.commits / r.seconds for r in per_batch),
        "runs": [asdict(r) | {"steps_per_s": r.steps_per_s} for r in product + grouped + per_batch],
    }
    if args.json:
        print(json.dumps(summary, indent=1))
        return
    print(
        f"durable step commits, SQLite WAL synchronous=FULL, {args.sessions} sessions x "
        f"{args.batch}-step batches, {args.repeats} interleaved repeat(s), medians"
    )
    print(
        f"load average (1 min) {load_before:.2f} before, {load_after:.2f} after; "
        f"{os.cpu_count()} CPUs"
    )
    print(f"{'path':<34}{'steps/s':>10}{'steps/commit':>14}{'CPU ms/1000 steps':>19}")
    for name, runs in (
        ("product (group commit)", product),
        ("raw sqlite3, same groups", grouped),
        ("raw sqlite3, one tx per batch", per_batch),
    ):
        spc = statistics.median(r.steps_per_commit for r in runs)
        cpu = statistics.median(r.cpu_seconds / r.steps * 1e6 for r in runs)
        print(f"{name:<34}{med(runs):>10.0f}{spc:>14.1f}{cpu:>19.0f}")
    tx_rate = summary["raw_transactions_per_s"]
    print(
        f"raw sqlite3 committed {tx_rate:.0f} transactions/s one batch at a time: this disk's "
        "fsync rate, which sets the baseline (issue 14 measured 275-344/s on its machine)"
    )
    verdict = "OK" if ratio >= 0.8 else "MISSED"
    note = "" if max(load_before, load_after) <= 3 else " (load > 3: not a verdict)"
    print(f"target product >= 0.8x raw sqlite3 (one tx per batch): {ratio:.2f}x {verdict}{note}")
    print(f"product vs raw sqlite3 with the product's groups (the ceiling): {ceiling:.2f}x")
    cpu = statistics.median(r.cpu_seconds / r.steps for r in product)
    print(
        f"the product's CPU per step bounds it at {1 / cpu:.0f} steps/s on one free core "
        "(its whole process: clients, event loop, prepare and writer threads)"
    )


if __name__ == "__main__":
    main()
