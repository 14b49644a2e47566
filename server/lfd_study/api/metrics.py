"""What the web process measures about itself, for `/metrics` (Prometheus) and the dashboard.

One :class:`Metrics` per app (its own registry, no import-time globals: tests run several
apps side by side). The figures:

- ``lfd_teleop_step_seconds``: a command's simulation step and frame encoding on the server
  (the ``server_us`` every frame carries);
- ``lfd_teleop_turnaround_seconds``: a command's arrival at the socket to its frame handed
  to the socket, less the deliberate wait of a command sent early (the protocol's rate) —
  the server's share of the participant's round trip; the network's share only the
  browser sees (``benchmarks/bench_ws.py`` measures both);
- ``lfd_teleop_start_seconds``: an episode's `start` to its first frame (the store's
  `begin` included); ``lfd_teleop_end_seconds``: the last step's frame to `end` (its
  steps committed and the trajectory finished);
- ``lfd_step_commit_seconds`` and ``lfd_steps_stored_total``: each group commit's
  transaction and the steps it stored;
- ``lfd_db_lane_wait_seconds{lane}`` and ``lfd_db_lane_run_seconds{lane}``: how long each
  job of the database lanes (`db.lanes`: ``interactive`` — starts, finishes, link lookups —
  and ``bulk``, the group commits) waited for its thread and then ran: a slow start's time
  is one or the other;
- ``lfd_teleop_sessions_live`` / ``lfd_teleop_episodes_live``, ``lfd_teleop_steps_per_second``
  (executed steps over the last ten seconds, all sessions);
- ``lfd_jobs{status}`` and ``lfd_job_duration_seconds{kind}``, read from the database at
  each scrape (the workers are other processes, maybe on other hosts);
- the process's own (``process_resident_memory_bytes``, CPU seconds...).
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import read_only_unit_of_work
from lfd_study.db.models import Job, JobStatus

#: Latency buckets (seconds) for the per-step figures: the 33 ms deadline of 30 Hz in the middle.
STEP_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.033, 0.05, 0.1, 0.25, 1.0)
#: Buckets for commits, episode start/end (tens of ms to seconds).
SLOW_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
JOB_BUCKETS = (1.0, 5.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0)
RATE_WINDOW_S = 10
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class RateWindow:
    """Events per second over the last `window_s` whole seconds (thread-safe)."""

    def __init__(self, window_s: int = RATE_WINDOW_S, clock: Callable[[], float] = time.monotonic):
        self.window_s = window_s
        self._clock = clock
        self._buckets: collections.deque[list[int]] = collections.deque()
        self._lock = threading.Lock()

    def add(self, n: int = 1) -> None:
        second = int(self._clock())
        with self._lock:
            if self._buckets and self._buckets[-1][0] == second:
                self._buckets[-1][1] += n
            else:
                self._buckets.append([second, n])
            self._trim(second)

    def rate(self) -> float:
        second = int(self._clock())
        with self._lock:
            self._trim(second)
            done = sum(n for s, n in self._buckets if s < second)
        return done / self.window_s

    def _trim(self, second: int) -> None:
        while self._buckets and self._buckets[0][0] < second - self.window_s:
            self._buckets.popleft()


class JobCollector(Collector):
    """The job queue as the database holds it, read at each scrape."""

    def __init__(self, factory: sessionmaker[Session]) -> None:
        self._factory = factory

    def collect(self) -> Iterator[Metric]:
        with read_only_unit_of_work(self._factory) as s:  # a read: never behind the writer
            counts = job_counts(s)
            finished = s.execute(
                select(Job.kind, Job.started_at, Job.finished_at).where(
                    Job.status.in_((JobStatus.DONE, JobStatus.FAILED)),
                    Job.started_at.is_not(None),
                    Job.finished_at.is_not(None),
                )
            ).all()
        depth = GaugeMetricFamily("lfd_jobs", "Jobs in the queue by status", labels=["status"])
        for status in JobStatus:
            depth.add_metric([status.value], float(counts[status.value]))
        yield depth
        durations: dict[str, list[float]] = collections.defaultdict(list)
        for job_kind, started, ended in finished:
            if started is not None and ended is not None:
                durations[job_kind.value].append(max(0.0, (ended - started).total_seconds()))
        hist = HistogramMetricFamily(
            "lfd_job_duration_seconds", "Finished jobs' run time by kind", labels=["kind"]
        )
        for kind, values in sorted(durations.items()):
            buckets = [(str(b), float(sum(v <= b for v in values))) for b in JOB_BUCKETS]
            buckets.append(("+Inf", float(len(values))))
            hist.add_metric([kind], buckets, sum_value=sum(values))
        yield hist


@dataclass(frozen=True)
class Quantiles:
    count: int
    p50: float | None
    p99: float | None


def bucket_counts(hist: Histogram) -> list[tuple[float, float]]:
    """A histogram's (upper bound, cumulative count) pairs, +Inf last."""
    return [
        (float(sample.labels["le"]), sample.value)
        for metric in hist.collect()
        for sample in metric.samples
        if sample.name.endswith("_bucket")
    ]


def quantiles_from_buckets(buckets: list[tuple[float, float]]) -> Quantiles:
    """p50/p99 estimated from cumulative buckets (linear within a bucket, Prometheus's
    `histogram_quantile`); beyond the last finite bound the bound is all that is known."""
    total = int(buckets[-1][1]) if buckets else 0
    if total == 0:
        return Quantiles(0, None, None)

    def quantile(q: float) -> float:
        rank = q * total
        lower, below = 0.0, 0.0
        for bound, count in buckets:
            if count >= rank:
                if math.isinf(bound):
                    return lower
                inside = count - below
                return lower + (bound - lower) * ((rank - below) / inside if inside else 1.0)
            lower, below = bound, count
        return lower

    return Quantiles(total, quantile(0.5), quantile(0.99))


class RecentQuantiles:
    """A histogram's quantiles over about the last `window_s` (since start when younger):
    the difference between its buckets now and a snapshot taken at least that long ago."""

    def __init__(self, hist: Histogram, window_s: float = 60.0, every_s: float = 5.0) -> None:
        self.hist = hist
        self.window_s = window_s
        self.every_s = every_s
        self._snapshots: collections.deque[tuple[float, list[tuple[float, float]]]]
        self._snapshots = collections.deque()
        self._lock = threading.Lock()

    def quantiles(self, now: float) -> Quantiles:
        current = bucket_counts(self.hist)
        with self._lock:
            snaps = self._snapshots
            if not snaps or now - snaps[-1][0] >= self.every_s:
                snaps.append((now, current))
            while len(snaps) > 1 and now - snaps[1][0] >= self.window_s:
                snaps.popleft()
            base = snaps[0][1] if now - snaps[0][0] >= self.window_s else None
        if base is None:
            return quantiles_from_buckets(current)
        return quantiles_from_buckets(
            [(b, c - c0) for (b, c), (_, c0) in zip(current, base, strict=True)]
        )


class Metrics:
    """The app's instruments; the socket and the group commit call the `observe_*` hooks."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        sessions_live: Callable[[], int],
        episodes_live: Callable[[], int],
    ) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.step = Histogram(
            "lfd_teleop_step_seconds", "Simulation step and frame encoding per command",
            buckets=STEP_BUCKETS, registry=r,
        )  # fmt: skip
        self.turnaround = Histogram(
            "lfd_teleop_turnaround_seconds", "Command in to frame out on the server",
            buckets=STEP_BUCKETS, registry=r,
        )  # fmt: skip
        self.start = Histogram(
            "lfd_teleop_start_seconds", "Episode start message to its first frame",
            buckets=SLOW_BUCKETS, registry=r,
        )  # fmt: skip
        self.end = Histogram(
            "lfd_teleop_end_seconds", "An episode's last frame to its end message",
            buckets=SLOW_BUCKETS, registry=r,
        )  # fmt: skip
        self.commit = Histogram(
            "lfd_step_commit_seconds", "One group commit's transaction (all sessions' steps)",
            buckets=SLOW_BUCKETS, registry=r,
        )  # fmt: skip
        self.lane_wait = Histogram(
            "lfd_db_lane_wait_seconds", "A database job's wait in its lane (db.lanes)",
            ["lane"], buckets=SLOW_BUCKETS, registry=r,
        )  # fmt: skip
        self.lane_run = Histogram(
            "lfd_db_lane_run_seconds", "A database job's run time in its lane (db.lanes)",
            ["lane"], buckets=SLOW_BUCKETS, registry=r,
        )  # fmt: skip
        self.stored = Counter("lfd_steps_stored", "Steps committed", registry=r)
        self._steps = RateWindow()
        self._stored_total = 0
        live = Gauge("lfd_teleop_sessions_live", "Open teleop sockets", registry=r)
        live.set_function(lambda: float(sessions_live()))
        episodes = Gauge("lfd_teleop_episodes_live", "Episodes with a live world", registry=r)
        episodes.set_function(lambda: float(episodes_live()))
        rate = Gauge(
            "lfd_teleop_steps_per_second",
            f"Executed steps per second, all sessions, over the last {RATE_WINDOW_S} s",
            registry=r,
        )
        rate.set_function(self._steps.rate)
        self.sessions_live = sessions_live
        self.episodes_live = episodes_live
        r.register(JobCollector(factory))
        ProcessCollector(registry=r)
        self.recent = {
            name: RecentQuantiles(hist)
            for name, hist in (
                ("step", self.step),
                ("turnaround", self.turnaround),
                ("start", self.start),
                ("end", self.end),
                ("commit", self.commit),
                ("lane_wait_interactive", self.lane_wait.labels("interactive")),
                ("lane_wait_bulk", self.lane_wait.labels("bulk")),
            )
        }

    def observe_step(self, step_s: float, turnaround_s: float) -> None:
        self.step.observe(step_s)
        self.turnaround.observe(turnaround_s)
        self._steps.add()

    def observe_start(self, seconds: float) -> None:
        self.start.observe(seconds)

    def observe_end(self, seconds: float) -> None:
        self.end.observe(seconds)

    def observe_lane(self, lane: str, waited_s: float, ran_s: float) -> None:
        """A job of the database lanes ran (from its thread: the histograms take a lock)."""
        self.lane_wait.labels(lane).observe(waited_s)
        self.lane_run.labels(lane).observe(ran_s)

    def observe_commit(self, seconds: float, steps: int, batches: int) -> None:
        del batches  # one transaction whatever the number of sessions in it
        self.commit.observe(seconds)
        self.stored.inc(steps)
        self._stored_total += steps

    def steps_per_second(self) -> float:
        return self._steps.rate()

    def exposition(self) -> bytes:
        return generate_latest(self.registry)

    def summary(self, session: Session) -> dict[str, Any]:
        """The dashboard's figures: the same instruments, latencies over the last minute
        (`session`: the request's own unit of work, which already holds SQLite's lock)."""
        now = time.monotonic()
        jobs = job_counts(session)
        return {
            "sessions_live": self.sessions_live(),
            "episodes_live": self.episodes_live(),
            "steps_per_second": self._steps.rate(),
            "steps_stored": self._stored_total,
            "latency": {name: r.quantiles(now) for name, r in self.recent.items()},
            "jobs": jobs,
            "rss_mb": resident_mb(),
        }


def job_counts(s: Session) -> dict[str, int]:
    rows = s.execute(select(Job.status, func.count()).group_by(Job.status))
    counts = {status.value: int(n) for status, n in rows}
    return {status.value: counts.get(status.value, 0) for status in JobStatus}


def resident_mb() -> float | None:
    """This process's resident set size (Linux), or None where /proc does not exist."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
