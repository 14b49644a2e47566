"""Does an export stall a running study? Participants' step-commit latency before and during.

A temporary SQLite store holds a study with 10 participants and >= 10,000 stored steps.
Ten synthetic participants then teleoperate at 10 Hz, their steps stored the way the
server stores them: every 200 ms (the default `commit_interval_s`) the group commit
(`api.ws.group_commit.commit_group`: one transaction, a savepoint per participant,
`record_steps`, BEGIN IMMEDIATE, synchronous=FULL) takes each participant's new steps,
and the latency of every commit is recorded. Interleaved windows, repeated:

- ``before``: no export running (the same-run baseline), as long as the last export;
- ``during``: ``lfd-study export`` (CSV + dictionary + SQLite copy) runs in its own process,
  as an analyst runs it, reading from its snapshot;
- ``locked`` (``--locked``): the same export run while its process holds the write lock
  (``BEGIN IMMEDIATE``) for the export's duration — how exports behaved before snapshots.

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
from sqlalchemy import insert
from sqlalchemy.exc import OperationalError

from lfd_study.api.ws.connection import StepRecord
from lfd_study.api.ws.group_commit import commit_group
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
TICK_S = 0.2


@dataclass
class Recorder:
    """Commit latencies with their start times, from every participant thread."""

    samples: list[tuple[float, float, bool]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, start: float, latency: float, *, failed: bool = False) -> None:
        with self.lock:
            self.samples.append((start, latency, failed))

    def between(self, a: float, b: float) -> list[float]:
        """Latencies of the commits begun in [a, b), failed ones (busy timeout) included."""
        with self.lock:
            return [lat for start, lat, _ in self.samples if a <= start < b]

    def failures(self, a: float, b: float) -> int:
        with self.lock:
            return sum(1 for start, _, failed in self.samples if failed and a <= start < b)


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
    """The server's commit path for 10 teleoperating participants: every tick, each one's
    new steps (10 Hz) stored together by `commit_group`, one transaction (the product's
    `GroupCommitter` does exactly this on its bulk lane). A new trajectory at the horizon."""
    engine = make_engine(url)
    factory = make_session_factory(engine)
    state = SceneState.from_json(state_json)
    per_tick = round(TICK_S * 10)
    live: dict[int, tuple[int, int]] = {}  # participant -> (trajectory, next t)
    slot = 0
    next_tick = time.monotonic()
    try:
        while not stop.is_set():
            for pid in people:
                tid, t = live.get(pid, (0, horizon))
                if t + per_tick > horizon:
                    with unit_of_work(factory) as s:  # the episode start, its own unit
                        live[pid] = (_new_trajectory(s, pid, slot, state_json), 0)
                    slot += 1
            batches = []
            for pid, (tid, t) in live.items():
                steps = [
                    StepRecord(
                        t=t + i,
                        state=state,
                        control=(0.1, 0.5),
                        raw_input={"device": "bench", "values": [0.1, 0.5]},
                        server_time=m.utcnow(),
                    )
                    for i in range(per_tick)
                ]
                batches.append((pid, tid, steps))
            start = time.monotonic()
            try:
                outcomes, _ = commit_group(factory, batches)
            except OperationalError:  # the busy timeout ran out: nothing stored, retry
                rec.add(start, time.monotonic() - start, failed=True)
                continue
            rec.add(start, time.monotonic() - start)
            bad = [o for o in outcomes if not isinstance(o, int)]
            if bad:
                raise RuntimeError(f"refused: {bad[0]}")
            live = {pid: (tid, t + per_tick) for pid, (tid, t) in live.items()}
            next_tick += TICK_S
            stop.wait(max(0.0, next_tick - time.monotonic()))
    except Exception as exc:  # reported, never silent
        rec.errors.append(f"committer: {exc!r}")
    finally:
        engine.dispose()


def child_export(url: str, study: int, out: str, locked: bool) -> None:
    """Run in the export's own process: the export, optionally under the write lock."""
    import sqlite3

    from lfd_study.analysis.export import export_study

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
    args = [
        sys.executable,
        __file__,
        "--child-export",
        url,
        str(study),
        str(out),
    ]
    if locked:
        args.append("--child-locked")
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
                if kind == "before":  # as long as the last export took, for equal samples
                    last = [d for ds in durations.values() for d in ds[-1:]]
                    a = time.monotonic()
                    time.sleep(max([args.before_s, *last]))
                    b = time.monotonic()
                else:
                    a, b = run_export(url, study, Path(tmp) / f"out-{kind}-{r}", kind == "locked")
                    durations[kind].append(b - a)
                windows[kind].append(rec.between(a, b))
                failed[kind] += rec.failures(a, b)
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
            "commits": [len(run) for run in runs],
            "p50_ms_median": statistics.median(_pct(run, 50) for run in runs),
            "p99_ms_median": statistics.median(_pct(run, 99) for run in runs),
            "p99_ms_pooled": _pct(pooled, 99),
            "max_ms": max(pooled) * 1000 if pooled else float("nan"),
            "failed_commits": failed[kind],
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
            f"{kind:>7}: commits {w['commits']}, p50 {w['p50_ms_median']:.1f} ms, "
            f"p99 {w['p99_ms_median']:.1f} ms (pooled {w['p99_ms_pooled']:.1f}, "
            f"max {w['max_ms']:.1f}), failed {w['failed_commits']}{extra}"
        )
    print(f"p99 during / before: {summary['ratio_p99_during_before']:.2f} (target <= 1.5)")
    if args.locked:
        print(f"p99 locked / before: {summary['ratio_p99_locked_before']:.2f}")
    if rec.errors:
        print("errors:", *rec.errors, sep="\n  ")


if __name__ == "__main__":
    main()
