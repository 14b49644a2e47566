"""The options every command that touches the study store shares, and how it opens it.

One dialect across the CLI: ``--db URL`` (else ``LFD_DATABASE_URL``, else
``./data/lfd_study.sqlite3``) and ``--study ID``. A command opens the database through
:func:`open_engine`, which refuses a missing or unmigrated database in one line naming
``lfd-study db upgrade`` — instead of a long traceback from the first query that meets a
missing table, or an empty SQLite file created as a side effect.
Heavy imports (SQLAlchemy, Alembic) happen inside the functions so ``--help`` stays instant.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session, sessionmaker

DbOption = Annotated[
    str | None,
    typer.Option(
        "--db",
        help="Database URL; default LFD_DATABASE_URL, else ./data/lfd_study.sqlite3.",
    ),
]
StudyOption = Annotated[int, typer.Option("--study", help="Id of the study.")]


def fail(message: str, code: int = 1) -> NoReturn:
    """End the command with a one-line error on standard error."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


def resolve_url(db: str | None) -> str:
    from lfd_study.db.engine import database_url

    return database_url(db)


def open_engine(db: str | None, *, check_durability: bool = True, code: int = 1) -> Engine:
    """The engine of a database that exists and is migrated to head, else a one-line exit."""
    from sqlalchemy.engine import make_url

    from lfd_study.db.engine import make_engine
    from lfd_study.db.migrate import is_current

    url = resolve_url(db)
    parsed = make_url(url)
    upgrade = f"run `lfd-study db upgrade --db {parsed.render_as_string(hide_password=True)}`"
    if parsed.get_backend_name() == "sqlite" and not Path(parsed.database or "").is_file():
        fail(f"no SQLite database at {parsed.database!r}; {upgrade} first", code)
    engine = make_engine(url, check_durability=check_durability)
    if not is_current(engine):
        engine.dispose()
        fail(f"the database is not migrated to the current schema; {upgrade}", code)
    return engine


def session_factory(db: str | None, *, code: int = 1) -> sessionmaker[Session]:
    """Sessions on :func:`open_engine`'s engine."""
    from lfd_study.db.engine import make_session_factory

    return make_session_factory(open_engine(db, code=code))
