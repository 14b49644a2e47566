"""`lfd-study serve` and `lfd-study demo`: the participant web app."""

from __future__ import annotations

import signal
import sys
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, resolve_url
from lfd_study.cli.workers import worker_processes

REPO_ROOT = Path(__file__).resolve().parents[3]


def _uvicorn(settings: object, host: str, port: int) -> None:
    from lfd_study.api.app import create_app
    from lfd_study.api.logging_setup import configure_logging
    from lfd_study.api.serving import SWITCH_INTERVAL_S, study_server
    from lfd_study.api.settings import ApiSettings
    from lfd_study.sim import pile_draws

    assert isinstance(settings, ApiSettings)
    configure_logging(settings.log_level, settings.log_format)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    pile_draws.use_helper_process()  # the piles' CPU off this process's GIL (issue 14)
    settings = settings.model_copy(update={"host": host, "port": port})
    study_server(create_app(settings), settings, host, port).run()


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _worker(database_url: str, backend: str, policy_dir: Path) -> AbstractContextManager[None]:
    """The server's training worker, which must not outlive the server.

    uvicorn shuts down gracefully on SIGTERM and then raises the signal again with the
    previous handler in place; with Python's default handler the process would die right
    there, before `worker_processes` could stop the worker (systemd's and `docker stop`'s
    SIGTERM used to leave it polling the database, re-parented to init). A handler that
    raises SystemExit lets its `finally` run. For a SIGKILL or a crash, which run no code,
    the worker watches for its parent's death itself (`--exit-with-parent`).
    """
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    return worker_processes(database_url, backend=backend, policy_dir=policy_dir)


def register(app: typer.Typer) -> None:
    @app.command()
    def serve(
        host: Annotated[str, typer.Option(help="interface to listen on")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="TCP port")] = 8000,
        worker: Annotated[bool, typer.Option(help="also run a training worker")] = True,
        db: DbOption = None,
    ) -> None:
        """Migrate the database and serve the app (other settings from LFD_* variables)."""
        from lfd_study.api.settings import ApiSettings
        from lfd_study.db.migrate import upgrade

        settings = ApiSettings()
        url = resolve_url(db or settings.database_url)
        upgrade(url)
        settings = settings.model_copy(update={"database_url": url})
        if worker:
            with _worker(url, settings.learning_backend, settings.policy_dir):
                _uvicorn(settings, host, port)
        else:
            _uvicorn(settings, host, port)

    @app.command()
    def demo(
        host: Annotated[str, typer.Option(help="interface to listen on")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="TCP port")] = 8000,
        protocol: Annotated[Path, typer.Option(help="protocol of the demo study")] = REPO_ROOT
        / "study_protocols"
        / "pilot.yaml",
        participants: Annotated[int, typer.Option(min=1, max=50)] = 3,
        db: DbOption = None,
    ) -> None:
        """Migrate the database, seed a demo study, print participant links, and serve."""
        from lfd_study.api.demo import seed_demo
        from lfd_study.api.settings import ApiSettings
        from lfd_study.db.engine import make_engine, make_session_factory
        from lfd_study.db.migrate import upgrade

        settings = ApiSettings()
        url = resolve_url(db or settings.database_url)
        upgrade(url)
        if not (settings.frontend_dist / "index.html").is_file():
            typer.echo("warning: frontend/dist is missing; run `make frontend`", err=True)
        engine = make_engine(url)
        links_file = Path("data") / "demo-links.json"
        seeded = seed_demo(make_session_factory(engine), protocol, links_file, participants)
        engine.dispose()
        typer.echo(
            f"{'Created' if seeded.created else 'Using'} demo study {seeded.study_id} "
            f"({protocol.name}). Participant links:"
        )
        for code, path in seeded.links:
            typer.echo(f"  {code}: http://{host}:{port}{path}")
        typer.echo(f"Experimenter dashboard: http://{host}:{port}/admin")
        if seeded.experimenter is not None:
            username, password = seeded.experimenter
            typer.echo(f"  log in as {username!r} with password {password!r}")
        else:
            typer.echo("  (create an account with `lfd-study admin create-user NAME`)")
        settings = settings.model_copy(update={"database_url": url})
        with _worker(url, settings.learning_backend, settings.policy_dir):
            _uvicorn(settings, host, port)
