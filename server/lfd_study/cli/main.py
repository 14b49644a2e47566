"""Entry point of the `lfd-study` console script.

Each command group lives in its own module with a `register(app)` function, so that the
simulator, learning, store, web and analysis commands can grow without touching each other:
a new command is a new `*_cmd.py` module plus its one line in `COMMAND_MODULES`. The options
they share (`--db`, `--study`) are `lfd_study.cli.database`'s.
Heavy imports (torch, the database) happen inside the commands, keeping `--help` instant.
"""

from __future__ import annotations

from typing import Annotated

import typer

import lfd_study
from lfd_study.cli import (
    ablate_cmd,
    admin_cmd,
    analysis_cmd,
    calibrate_cmd,
    experiments_cmd,
    export_cmd,
    jobs_cmd,
    learn_cmd,
    power_cmd,
    recruit_cmd,
    serve_cmd,
    sim_cmd,
    store_cmd,
)

app = typer.Typer(
    name="lfd-study",
    help="Run and analyse HC-vs-RC Learning-from-Demonstration studies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)

COMMAND_MODULES = (
    sim_cmd,
    learn_cmd,
    experiments_cmd,
    store_cmd,
    export_cmd,
    jobs_cmd,
    serve_cmd,
    analysis_cmd,
    admin_cmd,
    power_cmd,
    ablate_cmd,
    calibrate_cmd,
    recruit_cmd,
)
for _module in COMMAND_MODULES:
    _module.register(app)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"lfd-study {lfd_study.__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", is_eager=True, callback=_print_version
        ),
    ] = False,
) -> None:
    """Run and analyse HC-vs-RC Learning-from-Demonstration studies."""


def main() -> None:
    """Run the CLI (the `lfd-study` console script)."""
    app()


if __name__ == "__main__":
    main()
