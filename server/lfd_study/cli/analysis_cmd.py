"""`lfd-study report`: the paper's figures and tables for a stored study.

The database, SQLAlchemy and matplotlib are imported inside the command so `--help`
stays instant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, StudyOption, fail, open_engine


def register(app: typer.Typer) -> None:
    """Add the analysis commands to `app`."""
    app.command("report")(report)


def report(
    study: StudyOption,
    out: Annotated[Path, typer.Option("--out", help="Folder for the report (created).")],
    db: DbOption = None,
    consistency_study: Annotated[
        int | None,
        typer.Option(
            "--consistency-study",
            help="A separate consistency study whose frames join Fig. 7 (as in the paper).",
        ),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the report's numbers as JSON.")
    ] = False,
    null_study: Annotated[
        int | None,
        typer.Option("--null-study", help="A simulated study's null run, shown beside it."),
    ] = None,
) -> None:
    """Write index.html, the figures (PNG + SVG) and the CSV tables of a study to OUT."""
    import json

    from lfd_study.analysis.compute import compute_analysis
    from lfd_study.analysis.loader import StudyNotFoundError, load_analysis_input
    from lfd_study.analysis.report import write_report
    from lfd_study.db import make_session_factory

    engine = open_engine(db, check_durability=False, code=2)
    try:
        with make_session_factory(engine)() as session:
            data = load_analysis_input(session, study, consistency_study_id=consistency_study)
            null_data = None if null_study is None else load_analysis_input(session, null_study)
    except StudyNotFoundError as exc:
        fail(str(exc), 2)
    finally:
        engine.dispose()
    result = compute_analysis(data)
    null = None if null_data is None else (null_data.study, compute_analysis(null_data))
    files = write_report(data, out, result=result, null=null)
    if as_json:
        typer.echo(json.dumps(result.to_dict(), indent=2, sort_keys=True))
        return
    typer.echo(
        f"study {data.study}: {len(data.participants)} participants "
        f"({len(data.excluded)} withdrawn, excluded)"
    )
    for point in result.success:
        typer.echo(
            f"  {point.n_demos:>3} demos: HC {point.hc.mean:.3f} ± {point.hc.sem:.3f}, "
            f"RC {point.rc.mean:.3f} ± {point.rc.sem:.3f}, paired t p = "
            f"{point.paired.paired_t.p_value:.3g}"
        )
    typer.echo(f"wrote {len(files.all())} files; open {files.html}")
