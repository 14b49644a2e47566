"""Experimenter commands of the study store.

``lfd-study db upgrade|downgrade|check``, ``lfd-study study create|status``,
``lfd-study enrol``, ``lfd-study simulate`` (exports: ``export_cmd``; ``worker``: ``jobs_cmd``).
The options are :mod:`lfd_study.cli.database`'s (``--db``, ``--study``).
Heavy imports happen inside the commands so that ``--help`` stays instant.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from lfd_study.cli.database import DbOption, StudyOption, fail, resolve_url, session_factory
from lfd_study.cli.workers import worker_processes

if TYPE_CHECKING:
    from sqlalchemy.orm import Session, sessionmaker

from lfd_study.cli.jobs_cmd import DEFAULT_POLICY_DIR


def register(app: typer.Typer) -> None:
    """Add the store's command groups and commands to `app`."""
    db_app = typer.Typer(help="Database migrations.", no_args_is_help=True)
    study_app = typer.Typer(help="Create studies and see their progress.", no_args_is_help=True)
    app.add_typer(db_app, name="db")
    app.add_typer(study_app, name="study")

    @db_app.command("upgrade")
    def db_upgrade(db: DbOption = None, revision: Annotated[str, typer.Option()] = "head") -> None:
        """Migrate the database to `revision` (default: the newest)."""
        from lfd_study.db import migrate

        migrate.upgrade(resolve_url(db), revision)
        typer.echo(f"database at {revision}")

    @db_app.command("downgrade")
    def db_downgrade(
        revision: Annotated[str, typer.Option(help="target revision, e.g. -1 or base")],
        db: DbOption = None,
    ) -> None:
        """Migrate the database down to `revision` (explicit: data may be dropped)."""
        from lfd_study.db import migrate

        migrate.downgrade(resolve_url(db), revision)
        typer.echo(f"database at {revision}")

    @db_app.command("check")
    def db_check(db: DbOption = None) -> None:
        """Fail when the models and the migrated schema disagree (`alembic check`)."""
        from lfd_study.db import migrate

        try:
            migrate.check(resolve_url(db))
        except migrate.MigrationMismatchError as exc:
            fail(str(exc))
        typer.echo("models and migrations agree")

    @study_app.command("create")
    def study_create(
        protocol: Annotated[Path, typer.Option(help="protocol YAML file")],
        name: Annotated[str | None, typer.Option(help="study name")] = None,
        db: DbOption = None,
    ) -> None:
        """Create a study from a protocol file (frozen into the study with its hash)."""
        from lfd_study.db.engine import unit_of_work
        from lfd_study.study import enrolment
        from lfd_study.study.protocol import ProtocolError, load_protocol

        try:
            proto, source = load_protocol(protocol)
        except ProtocolError as exc:
            fail(str(exc))
        with unit_of_work(session_factory(db)) as s:
            study = enrolment.create_study(s, proto, source, name=name, actor="cli")
            typer.echo(
                f"study {study.id}: {study.name} (protocol {proto.name} "
                f"v{proto.version}, sha256 {study.protocol_sha256[:12]})"
            )

    @study_app.command("status")
    def study_status(
        study: StudyOption,
        db: DbOption = None,
        as_json: Annotated[bool, typer.Option("--json")] = False,
    ) -> None:
        """Participants' phase, demos, policies and the counterbalancing table."""
        import dataclasses

        from rich.console import Console
        from rich.table import Table

        from lfd_study.db.engine import unit_of_work
        from lfd_study.study.errors import AppError
        from lfd_study.study.status import study_status as read_study_status

        try:
            with unit_of_work(session_factory(db)) as s:
                status = read_study_status(s, study)
        except AppError as exc:
            fail(exc.message)
        if as_json:
            typer.echo(json.dumps(dataclasses.asdict(status), indent=2))
            return
        console = Console()
        console.print(
            f"[bold]study {status.study_id}[/]: {status.name} "
            f"(protocol {status.protocol}, {status.protocol_sha256[:12]})"
        )
        table = Table(
            "code",
            "status",
            "block order",
            "phase",
            "HC demos",
            "RC demos",
            "policies",
            "evaluated",
        )
        for p in status.participants:
            table.add_row(
                p.code,
                p.status,
                " → ".join(p.block_order),
                f"{p.phase_index} {p.phase_id or ''}",
                str(p.demos["hc"]),
                str(p.demos["rc"]),
                str(p.policies),
                str(p.evaluations_complete),
            )
        console.print(table)
        console.print("orders: " + ", ".join(f"{k}: {v}" for k, v in status.order_counts.items()))
        console.print("jobs: " + (", ".join(f"{k}: {v}" for k, v in status.jobs.items()) or "none"))

    @app.command("enrol")
    def enrol(
        study: StudyOption,
        n: Annotated[int, typer.Option("-n", min=1, max=1000, help="participants")] = 1,
        base_url: Annotated[
            str, typer.Option(help="where the app is served")
        ] = "http://127.0.0.1:8000",
        db: DbOption = None,
    ) -> None:
        """Enrol participants; prints each one's link (shown once: only a hash is stored)."""
        from lfd_study.db.engine import unit_of_work
        from lfd_study.study import enrolment
        from lfd_study.study.errors import AppError

        try:
            with unit_of_work(session_factory(db)) as s:
                enrolments = enrolment.enrol(s, study, n, actor="cli")
        except AppError as exc:
            fail(exc.message)
        for e in enrolments:
            typer.echo(
                f"{e.code}\t{' → '.join(e.block_order) or '-'}\t{base_url.rstrip('/')}/p/{e.token}"
            )

    @app.command("simulate")
    def simulate(
        protocol: Annotated[Path, typer.Option(help="protocol YAML file")],
        participants: Annotated[int, typer.Option(min=1, max=200)] = 10,
        db: DbOption = None,
        backend: Annotated[str, typer.Option(help="torch or feature_ridge")] = "torch",
        workers: Annotated[int, typer.Option(min=1, max=16, help="worker processes")] = 2,
        drivers: Annotated[
            int, typer.Option(min=1, max=16, help="processes driving the participants")
        ] = 2,
        policy_dir: Annotated[Path, typer.Option()] = DEFAULT_POLICY_DIR,
        seed: Annotated[int, typer.Option()] = 0,
        export_dir: Annotated[
            Path | None, typer.Option("--export", help="export here afterwards")
        ] = None,
        report: Annotated[
            Path | None, typer.Option(help="write the simulation report (JSON)")
        ] = None,
        participants_model: Annotated[
            Path | None, typer.Option(help="participants' parameters from `lfd-study calibrate`")
        ] = None,
        null: Annotated[
            bool, typer.Option("--null", help="also run the null study (identical noise) beside")
        ] = False,
        seeds: Annotated[
            int, typer.Option(min=1, max=20, help="studies with seeds SEED, SEED+1, …")
        ] = 1,
        takeover_threshold: Annotated[
            float, typer.Option(help="HG: take over when intent and robot differ by more")
        ] = 0.6,
        reaction_steps: Annotated[
            int, typer.Option(min=0, help="HG: reaction delay before taking over (steps)")
        ] = 3,
        hand_back_threshold: Annotated[
            float, typer.Option(help="HG: the robot has recovered when it agrees within this")
        ] = 0.3,
        recover_steps: Annotated[
            int, typer.Option(min=0, help="HG: hand back after this many agreeing steps")
        ] = 4,
    ) -> None:
        """Synthetic participants take part through the engine, with real training jobs."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        from lfd_study.db import migrate
        from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
        from lfd_study.study.kernel.context import get_study
        from lfd_study.study.protocol import ProtocolError, load_protocol
        from lfd_study.study.simulate import simulate_study
        from lfd_study.supervisors.intervention import InterventionParams
        from lfd_study.supervisors.participants import ParticipantParams

        try:
            intervention = InterventionParams(
                threshold=takeover_threshold, delay_steps=reaction_steps,
                hand_back_threshold=hand_back_threshold, recover_steps=recover_steps,
            )  # fmt: skip
        except ValueError as exc:
            fail(str(exc))

        population = (
            None if participants_model is None else ParticipantParams.load(participants_model)
        )

        try:
            proto, source = load_protocol(protocol)
        except ProtocolError as exc:
            fail(str(exc))
        url = resolve_url(db)
        migrate.upgrade(url)
        factory = make_session_factory(make_engine(url))
        policy_dir.mkdir(parents=True, exist_ok=True)
        console = Console()
        n_phases = len(proto.plan(proto.block_ids))
        started = time.perf_counter()
        workers_running = worker_processes(
            url, backend=backend, policy_dir=policy_dir, count=workers, quiet=True, grace_s=30
        )
        with (
            workers_running,
            Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[phase]}"),
                TimeElapsedColumn(),
                console=console,
            ) as bar,
        ):
            rows: dict[str, Any] = {}
            jobs_row = bar.add_task("training jobs", total=None, phase="")

            def progress(code: str, phase_index: int, phase: str) -> None:
                if code not in rows:
                    rows[code] = bar.add_task(code, total=n_phases, phase="")
                done = phase in ("done", "withdrawn")
                bar.update(rows[code], completed=n_phases if done else phase_index, phase=phase)

            def jobs_progress(done: int, total: int, running: str) -> None:
                bar.update(jobs_row, completed=done, total=total, phase=running)

            runs: list[tuple[Any, Any]] = []
            for k in range(seeds):
                common: dict[str, Any] = {
                    "n_participants": participants, "backend": backend, "drivers": drivers,
                    "seed": seed + k, "progress": progress, "jobs_progress": jobs_progress,
                    "population": population, "intervention": intervention,
                }  # fmt: skip
                run = simulate_study(factory, proto, source, **common)
                # the null: the same participants and seed, identical noise in both conditions
                null_run = (
                    simulate_study(factory, proto, source, null=True, **common) if null else None
                )
                runs.append((run, null_run))
            result, null_result = runs[0]
        wall = time.perf_counter() - started
        console.print(
            f"study {result.study_id}: {participants} participants in {wall:.0f} s; "
            f"orders {result.order_counts}"
        )
        from rich.table import Table

        points = sorted({n for c in result.success.values() for d in c.values() for n in d})
        conditions = proto.conditions
        table = Table("code", *[f"{c} @{n}" for c in conditions for n in points])
        for code, by_condition in result.success.items():
            table.add_row(
                code,
                *[
                    f"{by_condition.get(c, {}).get(n, float('nan')):.2f}"
                    for c in conditions
                    for n in points
                ],
            )
        console.print(table)
        for run, null_run in runs:
            if null_run is not None:
                console.print(
                    f"study {run.study_id}: null run study {null_run.study_id} (identical noise)"
                )
                for line in _null_lines(factory, run.study_id, null_run.study_id):
                    console.print(line)
        if seeds > 1:
            for line in _seeds_lines(factory, runs):
                console.print(line)
        if report is not None:
            report.parent.mkdir(parents=True, exist_ok=True)
            report.write_text(
                json.dumps(
                    {
                        "study_id": result.study_id,
                        "wall_s": wall,
                        "participants": result.participants,
                        "order_counts": result.order_counts,
                        "success": result.success,
                        "null_study_id": None if null_result is None else null_result.study_id,
                        "null_success": None if null_result is None else null_result.success,
                        "runs": [
                            {
                                "seed": seed + k,
                                "study_id": run.study_id,
                                "null_study_id": None if n is None else n.study_id,
                            }
                            for k, (run, n) in enumerate(runs)
                        ],
                    },
                    indent=2,
                )
            )
        if export_dir is not None:
            from lfd_study.analysis.export import export_study

            with unit_of_work(factory) as s:
                get_study(s, result.study_id)
            written = export_study(factory, result.study_id, export_dir)
            console.print(f"exported {len(written)} files to {export_dir}")


def _null_lines(factory: sessionmaker[Session], study: int, null_study: int) -> list[str]:
    """The simulated comparison beside its null run, one line per demonstration count."""
    from lfd_study.analysis.compute import success_curve
    from lfd_study.analysis.loader import load_analysis_input
    from lfd_study.analysis.null_run import null_lines, null_rows

    with factory() as session:
        points = success_curve(load_analysis_input(session, study))
        null_points = success_curve(load_analysis_input(session, null_study))
    return null_lines(null_rows(points, null_points))


def _seeds_lines(factory: sessionmaker[Session], runs: list[tuple[Any, Any]]) -> list[str]:
    """Each simulated gap (and its null's) as mean ± SE over the seeds' studies."""
    from lfd_study.analysis.compute import success_curve
    from lfd_study.analysis.loader import load_analysis_input
    from lfd_study.analysis.null_run import seeds_lines

    with factory() as session:
        studies = [success_curve(load_analysis_input(session, r.study_id)) for r, _ in runs]
        nulls = None
        if all(n is not None for _, n in runs):
            nulls = [success_curve(load_analysis_input(session, n.study_id)) for _, n in runs]
    return seeds_lines(studies, nulls)
