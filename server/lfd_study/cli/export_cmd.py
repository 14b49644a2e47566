"""The analyst's commands: ``lfd-study export`` and ``lfd-study replay``.

``export --format csv|parquet|lerobot`` writes one study from a snapshot of the store, at
a lowered CPU priority (a running study is not stalled by it); ``replay --trajectory N``
re-simulates a stored trajectory and checks that it reproduces every stored state exactly.
Heavy imports happen inside the commands so that ``--help`` stays instant.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, StudyOption, fail, session_factory

#: How much `lfd-study export` lowers its own CPU priority.
EXPORT_NICENESS = 10


class Format(StrEnum):
    CSV = "csv"
    PARQUET = "parquet"
    LEROBOT = "lerobot"


def register(app: typer.Typer) -> None:
    """Add ``export`` and ``replay`` to `app`."""

    @app.command("export")
    def export(
        study: StudyOption,
        out: Annotated[Path, typer.Option("--out", help="output directory")],
        db: DbOption = None,
        fmt: Annotated[
            Format, typer.Option("--format", help="csv (default), parquet or lerobot")
        ] = Format.CSV,
        condition: Annotated[
            str | None, typer.Option(help="lerobot: only trajectories feeding hc, rc or hg")
        ] = None,
        participant: Annotated[
            str | None, typer.Option(help="lerobot: only this participant code")
        ] = None,
        color: Annotated[
            bool, typer.Option("--color", help="lerobot: add the colour view as images.top")
        ] = False,
        sqlite_copy: Annotated[
            bool, typer.Option("--sqlite/--no-sqlite", help="csv/parquet: add study.sqlite3")
        ] = True,
        interaction_log: Annotated[
            bool,
            typer.Option("--with-interaction-log", help="csv/parquet: include interaction_events"),
        ] = False,
    ) -> None:
        """Export a study: one CSV or typed Parquet file per table with a data dictionary,
        datapackage.json and a SQLite copy, or a LeRobot v3 dataset of its demonstrations."""
        import os

        from lfd_study.study.errors import AppError

        # Batch work: a study server on the same machine keeps its share of the CPU (the
        # snapshot already keeps the export off the write lock).
        os.nice(EXPORT_NICENESS)
        factory = session_factory(db)
        try:
            if fmt is Format.LEROBOT:
                from lfd_study.analysis.export_lerobot import export_lerobot

                written = export_lerobot(
                    factory, study, out, condition=condition, participant=participant,
                    color=color,
                )  # fmt: skip
            else:
                if condition is not None or participant is not None or color:
                    fail("--condition, --participant and --color apply to --format lerobot")
                from lfd_study.analysis.export import export_study

                written = export_study(factory, study, out, fmt=fmt.value, sqlite_copy=sqlite_copy)  # type: ignore[arg-type]
        except AppError as exc:
            fail(exc.message)
        for path in written:
            typer.echo(str(path))

    @app.command("replay")
    def replay(
        trajectory: Annotated[int, typer.Option("--trajectory", help="trajectory id")],
        db: DbOption = None,
    ) -> None:
        """Re-simulate a stored trajectory from its initial state with its stored controls
        and check that every stored state is reproduced exactly (exit 1 if not)."""
        from lfd_study.analysis.replay_check import check_replay
        from lfd_study.study.errors import AppError

        with session_factory(db)() as session:
            try:
                result = check_replay(session, trajectory)
            except AppError as exc:
                fail(exc.message)
        if not result.initial_state_matches:
            fail(f"trajectory {trajectory}: step 0 is not the stored initial state")
        if result.mismatches:
            first = result.mismatches[0]
            fail(
                f"trajectory {trajectory}: {len(result.mismatches)} of {result.steps} stored "
                f"states differ from the replay, the first at step {first}"
            )
        typer.echo(
            f"trajectory {trajectory}: {result.steps} steps replayed, every stored state "
            f"reproduced exactly; success stored {result.stored_success}, "
            f"replayed {result.replayed_success}"
        )
