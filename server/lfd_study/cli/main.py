"""Entry point of the `lfd-study` console script.

Each command group lives in its own module with a `register(app)` function, so that the
simulator, learning, store, web and analysis commands can grow without touching each other.
Heavy imports (torch, the database) happen inside the commands, keeping `--help` instant.
"""

from __future__ import annotations

import typer

from lfd_study.cli import (
    admin_cmd,
    analysis_cmd,
    experiments_cmd,
    learn_cmd,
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

for _module in (
    sim_cmd,
    learn_cmd,
    experiments_cmd,
    store_cmd,
    serve_cmd,
    analysis_cmd,
    admin_cmd,
):
    _module.register(app)


def main() -> None:
    """Run the CLI (the `lfd-study` console script)."""
    app()


if __name__ == "__main__":
    main()
