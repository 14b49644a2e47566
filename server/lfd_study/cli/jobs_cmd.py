"""The job queue's commands: ``lfd-study worker`` runs jobs, ``lfd-study jobs`` shows them
and retries one that failed for good.

A worker needs only the database URL: weights travel through the database
(:mod:`lfd_study.study.training.weights`), so it may run on any host with its own disk,
CPU or GPU (``--device``). Heavy imports happen inside the commands so ``--help`` stays
instant.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, fail, session_factory

DEFAULT_POLICY_DIR = Path("data") / "policies"


def register(app: typer.Typer) -> None:
    """Add ``worker`` and the ``jobs`` group to `app`."""
    jobs_app = typer.Typer(help="Training and evaluation jobs.", no_args_is_help=True)
    app.add_typer(jobs_app, name="jobs")

    @app.command("worker")
    def worker(
        db: DbOption = None,
        backend: Annotated[
            str, typer.Option(help="torch, feature_ridge or module:factory")
        ] = "torch",
        policy_dir: Annotated[
            Path, typer.Option(help="this host's cache of weights (its own disk)")
        ] = DEFAULT_POLICY_DIR,
        device: Annotated[
            str, typer.Option(help="auto (CUDA when present), cpu or cuda (torch backend)")
        ] = "auto",
        lease: Annotated[float, typer.Option(help="lease seconds (heartbeat every third)")] = 30.0,
        exit_when_idle: Annotated[bool, typer.Option(help="stop when the queue is empty")] = False,
        threads: Annotated[int, typer.Option(help="torch threads")] = 1,
        exit_with_parent: Annotated[
            bool, typer.Option(help="stop when the starting process dies (serve sets it)")
        ] = False,
    ) -> None:
        """Claim and run training/evaluation jobs until stopped (SIGTERM finishes cleanly).

        `serve` and `demo` start one of these in its own process: torch there cannot hold
        the server's GIL, so live teleoperation keeps its latency while a policy trains.
        Any number may run on other hosts against the same database.
        """
        os.environ.setdefault("OMP_NUM_THREADS", str(threads))
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s worker %(levelname)s %(message)s"
        )
        # The schema check at start would otherwise print alembic's plugin list each time.
        logging.getLogger("alembic").setLevel(logging.WARNING)
        # Signals and the parent watch before the backend loads: importing torch takes
        # seconds, and a server killed meanwhile must not leave this worker behind.
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        if exit_with_parent:
            from lfd_study.cli.parent_watch import exit_with_parent as watch

            watch(stop)
        from lfd_study.study.training.registry import DeviceUnavailableError, load_backend
        from lfd_study.study.worker import WorkerContext, run_worker

        if device not in ("auto", "cpu", "cuda"):
            fail(f"--device must be auto, cpu or cuda, not {device!r}")
        try:
            learner = load_backend(backend, device=device, threads=threads)
        except DeviceUnavailableError as exc:
            fail(str(exc))
        policy_dir.mkdir(parents=True, exist_ok=True)
        ctx = WorkerContext(session_factory(db), learner, policy_dir, lease_s=lease)
        done = run_worker(ctx, stop=stop, exit_when_idle=exit_when_idle, poll_s=0.5)
        typer.echo(f"worker ran {done} job(s)")

    @jobs_app.command("list")
    def jobs_list(
        db: DbOption = None,
        failed: Annotated[bool, typer.Option("--failed", help="only jobs failed for good")] = False,
    ) -> None:
        """Jobs, newest first: id, kind, status, attempts, participant, last error line."""
        from lfd_study.db.engine import unit_of_work
        from lfd_study.study.training.queue import list_jobs

        with unit_of_work(session_factory(db)) as s:
            for job in list_jobs(s, failed_only=failed):
                last = (job.error or "").strip().splitlines()[-1:] or [""]
                typer.echo(
                    f"{job.id}\t{job.kind.value}\t{job.status.value}\t"
                    f"{job.attempts}/{job.max_attempts}\t{job.participant_id or '-'}\t{last[0]}"
                )

    @jobs_app.command("retry")
    def jobs_retry(
        job_id: Annotated[int, typer.Argument(help="id of a job that failed for good")],
        reason: Annotated[str, typer.Option(help="why (kept in the audit log)")],
        db: DbOption = None,
    ) -> None:
        """Queue a job that failed for good again (audited): its attempts start afresh and
        the waiting participant's flow resumes once it finishes."""
        from lfd_study.db.engine import unit_of_work
        from lfd_study.study.errors import AppError
        from lfd_study.study.training.queue import retry_job

        try:
            with unit_of_work(session_factory(db)) as s:
                job = retry_job(s, job_id, actor="cli", reason=reason)
                typer.echo(f"job {job.id} ({job.kind.value}) queued again")
        except AppError as exc:
            fail(exc.message)
