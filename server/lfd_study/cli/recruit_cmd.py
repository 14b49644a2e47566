"""``lfd-study recruit``: open, reconfigure or close a study's self-enrolling link.

The same as the dashboard's recruitment tab, for a server run without one: it prints the
link to post on the panel (with the panel's parameters as placeholders), its state and the
counts by block order. ``--payments FILE`` writes the payment CSV (panel ids), audited.
"""

from __future__ import annotations

import csv
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from lfd_study.cli.database import DbOption, StudyOption, fail, session_factory


class Panel(StrEnum):
    PROLIFIC = "prolific"
    MTURK = "mturk"
    SONA = "sona"
    ANONYMOUS = "anonymous"


def register(app: typer.Typer) -> None:
    """Add ``recruit`` to `app`."""

    @app.command("recruit")
    def recruit(
        study: StudyOption,
        db: DbOption = None,
        panel: Annotated[Panel, typer.Option(help="the panel's parameter names")] = Panel.PROLIFIC,
        cap: Annotated[
            int | None, typer.Option(min=1, help="most participants (kept when not given)")
        ] = None,
        close: Annotated[bool, typer.Option("--close", help="close the link")] = False,
        base_url: Annotated[
            str, typer.Option(help="where the app is served")
        ] = "http://127.0.0.1:8000",
        payments: Annotated[
            Path | None, typer.Option(help="also write the payment CSV (panel ids) here")
        ] = None,
    ) -> None:
        """Open (or close) the study's shareable link; prints it and the counts."""
        from lfd_study.db.engine import unit_of_work
        from lfd_study.study import recruitment
        from lfd_study.study.errors import AppError
        from lfd_study.study.kernel.audit import audit

        names, key = recruitment.PANEL_PRESETS[panel.value]
        try:
            with unit_of_work(session_factory(db)) as s:
                existing = recruitment.link_of(s, study)
                if cap is None and existing is not None:
                    cap = existing.cap  # --close or a re-run keeps the cap
                link = recruitment.configure_link(
                    s, study, is_open=not close, cap=cap, id_params=names, key_param=key,
                    actor="cli",
                )  # fmt: skip
                status = recruitment.link_status(s, link)
                rows = recruitment.payment_rows(s, study) if payments is not None else []
                if payments is not None:
                    audit(s, "cli", "export.payments", study_id=study, rows=len(rows))
        except AppError as exc:
            fail(exc.message)
        url = f"{base_url.rstrip('/')}/r/{status.token}"
        query = "&".join(f"{n}={{{n}}}" for n in names)  # the panel fills each {NAME}
        state = "closed" if not status.is_open else "full" if status.full else "open"
        typer.echo(f"link\t{url}" + (f"?{query}" if query else ""))
        typer.echo(f"state\t{state}\t{status.enrolled}" + (f" of {cap}" if cap else ""))
        if payments is not None:
            with payments.open("w", newline="", encoding="utf-8") as fh:
                writer = csv.writer(fh)
                writer.writerow([*names, "participant_code", "status", "completed_at"])
                for r in rows:
                    writer.writerow(
                        [r.values.get(n, "") for n in names] + [r.code, r.status, r.completed_at]
                    )
            typer.echo(f"payments\t{payments}\t{len(rows)} rows")
