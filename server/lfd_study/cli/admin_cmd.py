"""`lfd-study report`: the paper's figures and tables for a stored study.

The database, SQLAlchemy and matplotlib are imported inside the command so `--help`
stays instant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the analysis commands to `app`."""
    app.command("report")(report)


def report(
    study: Annotated[int, typer.Option("--study", help="Id of the study to analyse.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the report (created).")],
    database_url: Annotated[
        str | None,
        typer.Option(
            "--database-url",
            help="SQLAlchemy URL; default LFD_DATABASE_URL, else ./data/lfd_study.sqlite3.",
        ),
    ] = None,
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
) -> None:
    """Write index.html, the figures (PNG + SVG) and the CSV tables of a study to OUT."""
    import json

    from sqlalchemy.engine import make_url

    from lfd_study.analysis.compute import compute_analysis
    from lfd_study.analysis.loader import StudyNotFoundError, load_analysis_input
    from lfd_study.analysis.report import write_report
    from lfd_study.db import database_url as resolve_url
    from lfd_study.db import make_engine, make_session_factory

    url = resolve_url(database_url)
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and not Path(parsed.database or "").is_file():
        # make_engine would create an empty database; a report of nothing helps nobody.
        typer.echo(f"error: no SQLite database at {parsed.database!r}", err=True)
        raise typer.Exit(code=2)
    engine = make_engine(url, check_durability=False)
    try:
        with make_session_factory(engine)() as session:
            data = load_analysis_input(session, study, consistency_study_id=consistency_study)
    except StudyNotFoundError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from exc
    finally:
        engine.dispose()
    result = compute_analysis(data)
    files = write_report(data, out, result=result)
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
