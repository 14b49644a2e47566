"""Does an export stall a running study? Participants' step-commit latency before and during.

A temporary SQLite store holds a study with 10 participants and >= 10,000 stored steps.
Ten synthetic participants then teleoperate at 10 Hz, their steps stored the way the
server stores them: every 200 ms (the default `commit_interval_s`) the group commit
(`api.ws.group_commit.commit_group`: one transaction, the group's rows read once, one
INSERT for every participant's steps, BEGIN IMMEDIATE, synchronous=FULL) takes each
participant's new steps;
every step's latency is recorded, from its tick to the commit that made it durable (what
a participant's acknowledgement waits for). Interleaved windows, repeated:

- ``before``: no export running (the same-run baseline), as long as the last export;
- ``during``: ``lfd-study export`` (CSV + dictionary + SQLite copy) runs in its own process,
  as an analyst runs it: reading from its snapshot, at its lowered CPU priority;
- ``locked`` (``--locked``): the same export run while its process holds the write lock
  (``BEGIN IMMEDIATE``) for the export's duration — how exports behaved before snapshots
  (a commit waiting out the 15 s busy timeout fails and is retried: ``failed commits``).

Prints p50/p99 per window (median over repeats, and pooled), the ratio during/before (the
target: p99 within 1.5x), the export's duration and the load average.

    python benchmarks/bench_export_under_load.py [--repeats R] [--locked] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import insert, select
from sqlalchemy.exc import OperationalError

from lfd_study.api.ws.group_commit import commit_group
from lfd_study.api.ws.records import StepRecord
from lfd_study.cli.export_cmd import EXPORT_NICENESS
from lfd_study.db import make_engine, make_session_factory, migrate, unit_of_work
from lfd_study.db import models as m
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_state
from lfd_study.sim.state import SceneState
from lfd_study.study import enrolment
from lfd_study.study.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[1]
N_PARTICIPANTS = 10
STORED_TRAJECTORIES = 25  # per participant, of `horizon` steps: 10 x 25 x 40 = 10,000 steps
TICK_S = 0.2  # the server's default commit_interval_s
HZ = 10  # the protocol's control rate: steps per participant per second


@dataclass
class Recorder:
    """Commit latencies with their start times, from every participant thread."""

    samples: list[tuple[float, float]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    failed: int = 0  # group commits that ran out of busy timeout (retried)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, tick: float, latency: float) -> None:
        with self.lock:
            self.samples.append((tick, latency))

    def between(self, a: float, b: float) -> list[float]:
        """Latencies of the steps whose tick fell in [a, b)."""
        with self.lock:
            return [lat for tick, lat in self.samples if a <= tick < b]


def _new_trajectory(session: Any, participant_id: int, slot: int, state_json: str) -> int:
    traj = m.Trajectory(
        participant_id=participant_id, phase_index=0, phase_id="bench.teleop",
        kind=m.TrajectoryKind.HC_DEMO, conditions=["hc"], slot=slot, attempt=0,
        initial_state=state_json, initial_state_seed=slot,
        status=m.TrajectoryStatus.RECORDING,
    )  # fmt: skip
    session.add(traj)
    session.flush()
    return traj.id


def build_store(url: str) -> tuple[int, list[int], str, int]:
    """A migrated store with a study, its participants and >= 10,000 stored steps."""
    migrate.upgrade(url)
    factory = make_session_factory(make_engine(url))
    protocol, source = load_protocol(ROOT / "study_protocols" / "pilot.yaml")
    horizon = protocol.settings.horizon
    state_json = training_state(WorldConfig(), protocol.settings.seed, 0).to_json()
    with unit_of_work(factory) as s:
        study = enrolment.create_study(s, protocol, source, name="export benchmark")
        enrolment.enrol(s, study.id, N_PARTICIPANTS)
        people = [p.id for p in s.query(m.Participant).filter_by(study_id=study.id)]
        for pid in people:  # each participant's connected browser (the sockets' fence)
            s.add(
                m.ParticipantSession(
                    participant_id=pid, active_participant_id=pid, client_info={},
                    session_key_sha256=f"{pid:064x}",
                )
            )  # fmt: skip
        rows = []
        for pid in people:
            for k in range(STORED_TRAJECTORIES):
                tid = _new_trajectory(s, pid, 1000 + k, state_json)
                rows += [
                    {
                        "trajectory_id": tid,
                        "t": t,
                        "state": state_json,
                        "control_rotation": 0.25,
                        "control_extension": -0.5,
                        "raw_input": {"device": "bench", "values": [0.25, -0.5]},
                        "driver": m.Driver.HUMAN,
                        "client_time": float(t),
                        "server_time": m.utcnow(),
                        "recorded_at": m.utcnow(),
                        "payload_sha256": f"{tid:032x}{t:032x}",
                    }
                    for t in range(horizon)
                ]
        s.execute(insert(m.Step), rows)
        study_id = study.id
    factory.kw["bind"].dispose()
    return study_id, people, state_json, len(rows)


def group_committer(
    url: str,
    people: list[int],
    state_json: str,
    horizon: int,
    rec: Recorder,
    stop: threading.Event,
) -> None:
    """The server's commit path for 10 participants teleoperating at 10 Hz: every tick the
    steps due so far are stored together by `commit_group`, one transaction (the product's
    `GroupCommitter` does exactly this on its bulk lane). Each step's latency is from its
    tick to the commit that made it durable, so a stalled commit counts for every step that
    waited behind it. A new trajectory at the horizon (the episode start, its own unit)."""
    engine = make_engine(url)
    factory = make_session_factory(engine)
    state = SceneState.from_json(state_json)
    with factory() as s:
        sessions = {
            ps.participant_id: ps.id
            for ps in s.scalars(
                select(m.ParticipantSession).where(m.ParticipantSession.participant_id.in_(people))
            )
        }
    live: dict[int, int] = {}  # participant -> trajectory; every one is at step `t`
    t, slot, done = horizon, 0, 0
    t0 = time.monotonic()
    try:
        while not stop.is_set():
            due = int((time.monotonic() - t0) * HZ)
            if due > done:
                if t >= horizon:
                    with unit_of_work(factory) as s:
                        live = {pid: _new_trajectory(s, pid, slot, state_json) for pid in people}
                    t, slot = 0, slot + 1
                take = min(due - done, horizon - t)
                batches = [
                    (pid, sessions[pid], tid, [_record(t + i, state) for i in range(take)])
                    for pid, tid in live.items()
                ]
                try:
                    outcomes, _ = commit_group(factory, batches)
                except OperationalError:  # the busy timeout ran out: nothing stored, retry
                    rec.failed += 1
                    continue
                bad = [o for o in outcomes if not isinstance(o, int)]
                if bad:
                    raise RuntimeError(f"refused: {bad[0]}")
                end = time.monotonic()
                for k in range(done, done + take):
                    rec.add(t0 + k / HZ, end - (t0 + k / HZ))
                done, t = done + take, t + take
                if due > done:
                    continue  # behind: commit the rest now
            next_tick = t0 + (int((time.monotonic() - t0) / TICK_S) + 1) * TICK_S
            stop.wait(max(0.0, next_tick - time.monotonic()))
    except Exception as exc:  # reported, never silent
        rec.errors.append(f"committer: {exc!r}")
    finally:
        engine.dispose()


def _record(t: int, state: SceneState) -> StepRecord:
    return StepRecord(
        t=t, state=state, control=(0.1, 0.5),
        raw_input={"device": "bench", "values": [0.1, 0.5]}, server_time=m.utcnow(),
    )  # fmt: skip


def child_export(url: str, study: int, out: str, locked: bool) -> None:
    """Run in the export's own process: the export, optionally under the write lock."""
    import sqlite3

    from lfd_study.analysis.export import export_study

    os.nice(EXPORT_NICENESS)  # as `lfd-study export` does
    holder = None
    if locked:
        holder = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None)
        holder.execute("PRAGMA busy_timeout = 15000")
        holder.execute("BEGIN IMMEDIATE")
    factory = make_session_factory(make_engine(url))
    export_study(factory, study, Path(out))
    if holder is not None:
        holder.execute("ROLLBACK")
        holder.close()


def run_export(url: str, study: int, out: Path, locked: bool) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "server"), "OMP_NUM_THREADS": "1"}
    if locked:
        args = [sys.executable, __file__, "--child-export", url, str(study), str(out)]
        args.append("--child-locked")
    else:  # the command an analyst runs
        cli = ["-m", "lfd_study.cli.main", "export", "--study", str(study), "--out", str(out)]
        args = [sys.executable, *cli, "--db", url]

    start = time.monotonic()
    done = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the export failed:\n{done.stderr[-3000:]}")
    return start, time.monotonic()


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1000, q)) if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--before-s", type=float, default=6.0)
    parser.add_argument("--locked", action="store_true", help="also run the locked baseline")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child-export", nargs=3, metavar=("URL", "STUDY", "OUT"))
    parser.add_argument("--child-locked", action="store_true")
    args = parser.parse_args()
    if args.child_export:
        url, study, out = args.child_export
        child_export(url, int(study), out, args.child_locked)
        return
    with tempfile.TemporaryDirectory(prefix="lfd-bench-export-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'store.sqlite3'}"
        protocol, _ = load_protocol(ROOT / "study_protocols" / "pilot.yaml")
        horizon = protocol.settings.horizon
        study, people, state_json, stored = build_store(url)
        rec, stop = Recorder(), threading.Event()
        threads = [
            threading.Thread(
                target=group_committer, args=(url, people, state_json, horizon, rec, stop)
            )
        ]
        for th in threads:
            th.start()
        time.sleep(2.0)  # warm-up: connections open, first trajectories made
        load_before = os.getloadavg()
        kinds = ["before", "during"] + (["locked"] if args.locked else [])
        windows: dict[str, list[list[float]]] = {k: [] for k in kinds}
        durations: dict[str, list[float]] = {k: [] for k in kinds if k != "before"}
        failed = dict.fromkeys(kinds, 0)
        for r in range(args.repeats):
            for kind in kinds:
                failed_so_far = rec.failed
                if kind == "before":  # as long as the last export took, for equal samples
                    last = [d for ds in durations.values() for d in ds[-1:]]
                    a = time.monotonic()
                    time.sleep(max([args.before_s, *last]))
                    b = time.monotonic()
                else:
                    a, b = run_export(url, study, Path(tmp) / f"out-{kind}-{r}", kind == "locked")
                    durations[kind].append(b - a)
                windows[kind].append(rec.between(a, b))
                failed[kind] += rec.failed - failed_so_far
                time.sleep(1.0)  # let a stalled queue drain before the next window
        stop.set()
        for th in threads:
            th.join()
        load_after = os.getloadavg()
    summary: dict[str, Any] = {
        "stored_steps_at_start": stored,
        "participants": N_PARTICIPANTS,
        "commit_every_s": TICK_S,
        "steps_per_participant_per_commit": round(TICK_S * 10),
        "load_before": load_before,
        "load_after": load_after,
        "errors": rec.errors,
        "windows": {},
    }
    for kind, runs in windows.items():
        pooled = [x for run in runs for x in run]
        summary["windows"][kind] = {
            "steps": [len(run) for run in runs],
            "p50_ms_median": statistics.median(_pct(run, 50) for run in runs),
            "p99_ms_median": statistics.median(_pct(run, 99) for run in runs),
            "p99_ms_pooled": _pct(pooled, 99),
            "max_ms": max(pooled) * 1000 if pooled else float("nan"),
            "failed_group_commits": failed[kind],
        }
        if kind in durations:
            summary["windows"][kind]["export_s_median"] = statistics.median(durations[kind])
    base = summary["windows"]["before"]["p99_ms_median"]
    summary["ratio_p99_during_before"] = summary["windows"]["during"]["p99_ms_median"] / base
    if args.locked:
        summary["ratio_p99_locked_before"] = summary["windows"]["locked"]["p99_ms_median"] / base
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(
        f"{stored} stored steps, {N_PARTICIPANTS} participants at 10 Hz group-committed "
        f"every {TICK_S * 1000:.0f} ms; load {load_before[0]:.1f} "
        f"before, {load_after[0]:.1f} after"
    )
    for kind, w in summary["windows"].items():
        extra = f", export {w['export_s_median']:.1f} s" if "export_s_median" in w else ""
        print(
            f"{kind:>7}: steps {w['steps']}, p50 {w['p50_ms_median']:.1f} ms, "
            f"p99 {w['p99_ms_median']:.1f} ms (pooled {w['p99_ms_pooled']:.1f}, "
            f"max {w['max_ms']:.1f}), failed commits {w['failed_group_commits']}{extra}"
        )
    print(f"p99 during / before: {summary['ratio_p99_during_before']:.2f} (target <= 1.5)")
    if args.locked:
        print(f"p99 locked / before: {summary['ratio_p99_locked_before']:.2f}")
    if rec.errors:
        print("errors:", *rec.errors, sep="\n  ")


if __name__ == "__main__":
    main()
