"""The CLI speaks one dialect: `--db` and `--study` wherever a command takes them, a
`--version`, and one line naming `lfd-study db upgrade` for a database that is not ready."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.core import TyperGroup
from typer.testing import CliRunner

import lfd_study
from lfd_study.cli.main import app

runner = CliRunner()


def _commands(group: TyperGroup, prefix: str = "") -> list[tuple[str, Any]]:
    found: list[tuple[str, Any]] = []
    for name, command in group.commands.items():
        if isinstance(command, TyperGroup):
            found.extend(_commands(command, f"{prefix}{name} "))
        else:
            found.append((f"{prefix}{name}", command))
    return found


COMMANDS = _commands(typer.main.get_group(app))


def test_every_database_and_study_option_has_the_one_name() -> None:
    db_commands = []
    for name, command in COMMANDS:
        for param in command.params:
            if param.name in ("db", "database_url", "database"):
                assert param.opts == ["--db"], f"{name}: {param.opts}"
                db_commands.append(name)
            if param.name in ("study", "study_id"):
                assert param.param_type_name == "option", f"{name} takes the study positionally"
                assert param.opts == ["--study"], f"{name}: {param.opts}"
    assert {"study status", "enrol", "export", "report", "admin create-user", "serve"} <= set(
        db_commands
    )


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output == f"lfd-study {lfd_study.__version__}\n"


@pytest.mark.parametrize(
    "args",
    [
        ["study", "status", "--study", "1"],
        ["enrol", "--study", "1"],
        ["export", "--study", "1", "--out", "unused"],
        ["report", "--study", "1", "--out", "unused"],
        ["admin", "create-user", "bob", "--password-stdin"],
    ],
    ids=lambda a: " ".join(a[:2]),
)
def test_an_unmigrated_database_is_one_line_naming_the_upgrade(
    args: list[str], tmp_path: Path
) -> None:
    path = tmp_path / "old.sqlite3"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE unrelated (x INTEGER)")
    conn.close()
    url = f"sqlite:///{path}"
    result = runner.invoke(app, [*args, "--db", url], input="a long enough password\n")
    assert result.exit_code in (1, 2)
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.output.strip().splitlines()
    assert lines == [
        f"error: the database is not migrated to the current schema; "
        f"run `lfd-study db upgrade --db {url}`"
    ]


def test_a_missing_sqlite_file_is_named_and_not_created(tmp_path: Path) -> None:
    path = tmp_path / "nope.sqlite3"
    result = runner.invoke(app, ["study", "status", "--study", "1", "--db", f"sqlite:///{path}"])
    assert result.exit_code == 1
    assert "no SQLite database" in result.output
    assert "lfd-study db upgrade" in result.output
    assert not path.exists()


def test_a_migrated_database_passes_the_check(sqlite_url: str) -> None:
    result = runner.invoke(app, ["study", "status", "--study", "999", "--db", sqlite_url])
    assert result.exit_code == 1
    assert "does not exist" in result.output
