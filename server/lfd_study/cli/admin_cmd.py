"""`lfd-study admin`: experimenter accounts for the dashboard.

The password is read from a hidden prompt (twice) or, for scripts, from standard input with
``--password-stdin`` — never from an argument, where it would land in the shell history and
the process list. The database is imported inside the commands so `--help` stays instant.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, fail, open_engine

admin_app = typer.Typer(
    name="admin", help="Experimenter accounts for the dashboard.", no_args_is_help=True
)

PasswordStdin = Annotated[
    bool, typer.Option("--password-stdin", help="Read the password from standard input.")
]


def register(app: typer.Typer) -> None:
    """Add the `admin` command group to `app`."""
    app.add_typer(admin_app, name="admin")


def _read_password(password_stdin: bool) -> str:
    if password_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    password: str = typer.prompt("Password", hide_input=True, confirmation_prompt=True)
    return password


def _run(db: str | None, action: str, username: str, password: str) -> None:
    from lfd_study.api.admin import auth
    from lfd_study.db import make_session_factory, unit_of_work
    from lfd_study.study.errors import AppError

    engine = open_engine(db, code=2)
    try:
        with unit_of_work(make_session_factory(engine)) as session:
            if action == "create":
                auth.create_account(session, username, password)
            else:
                auth.set_password(session, username, password)
    except AppError as exc:
        fail(exc.message, 2)
    finally:
        engine.dispose()


@admin_app.command("create-user")
def create_user(
    username: Annotated[str, typer.Argument(help="Letters, digits, '.', '_' or '-'.")],
    password_stdin: PasswordStdin = False,
    db: DbOption = None,
) -> None:
    """Create an experimenter account (the password is hashed with argon2)."""
    _run(db, "create", username, _read_password(password_stdin))
    typer.echo(f"created experimenter {username!r}; log in at /admin")


@admin_app.command("set-password")
def set_password(
    username: Annotated[str, typer.Argument()],
    password_stdin: PasswordStdin = False,
    db: DbOption = None,
) -> None:
    """Change an experimenter's password (their open sessions are ended)."""
    _run(db, "set", username, _read_password(password_stdin))
    typer.echo(f"password of {username!r} changed")
