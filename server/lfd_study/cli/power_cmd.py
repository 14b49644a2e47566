"""`lfd-study power`: participants needed to detect an HC − RC success gap.

From a pilot (`--study N`: its observed gap and SD of paired differences at the largest
demonstration count) or from stated assumptions (`--effect`, `--sd`), plus the binomial
floor that `--trials` evaluation states put under any study. Imports stay inside the
command so `--help` is instant.
"""

from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING, Annotated

import typer

from lfd_study.cli.database import DbOption, fail, open_engine

if TYPE_CHECKING:
    from lfd_study.analysis.power import PowerAnalysis


def register(app: typer.Typer) -> None:
    """Add the `power` command to `app`."""
    app.command("power")(power)


def power(
    study: Annotated[
        int | None, typer.Option("--study", help="Pilot study id (its gap and SD are used).")
    ] = None,
    effect: Annotated[
        float | None, typer.Option(help="Assumed HC − RC success difference (without --study).")
    ] = None,
    sd: Annotated[
        float | None,
        typer.Option(help="Assumed SD of the per-participant differences (without --study)."),
    ] = None,
    p_hc: Annotated[float, typer.Option(min=0.0, max=1.0, help="Assumed HC success.")] = 0.6,
    p_rc: Annotated[float, typer.Option(min=0.0, max=1.0, help="Assumed RC success.")] = 0.4,
    trials: Annotated[int, typer.Option(min=1, help="Held-out evaluation states.")] = 30,
    alpha: Annotated[float, typer.Option(min=1e-6, max=0.5, help="Two-sided α.")] = 0.05,
    target: Annotated[
        float, typer.Option("--power", min=0.01, max=0.999, help="Target power.")
    ] = 0.8,
    n_current: Annotated[
        int | None, typer.Option("--participants", min=2, help="Power at this many people.")
    ] = None,
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the analysis as JSON.")] = False,
) -> None:
    """Participants needed for the target power, and the binomial-noise floor."""
    from lfd_study.analysis.power import power_analysis
    from lfd_study.analysis.report_effects import power_text

    result: PowerAnalysis | None
    if study is not None:
        if effect is not None or sd is not None:
            raise typer.BadParameter("--study takes effect and SD from the pilot; drop them")
        result = _pilot(study, db)
        if result is None:
            fail(f"study {study} has no demonstration count with 2 pairs", 2)
        if (alpha, target) != (result.alpha, result.power):
            result = power_analysis(
                effect=result.effect, sd_difference=result.sd_difference, p_hc=result.p_hc,
                p_rc=result.p_rc, trials=result.trials, alpha=alpha, power=target,
                n_current=result.n_current, source=result.source,
            )  # fmt: skip
    else:
        if effect is None or sd is None:
            raise typer.BadParameter("give --study, or both --effect and --sd")
        result = power_analysis(
            effect=effect, sd_difference=sd, p_hc=p_hc, p_rc=p_rc, trials=trials,
            alpha=alpha, power=target, n_current=n_current,
        )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(dataclasses.asdict(result), indent=2, sort_keys=True))
    else:
        typer.echo(power_text(result))


def _pilot(study: int, db: str | None) -> PowerAnalysis | None:
    from lfd_study.analysis.compute import pilot_power, success_curve
    from lfd_study.analysis.loader import StudyNotFoundError, load_analysis_input
    from lfd_study.db import make_session_factory

    engine = open_engine(db, check_durability=False, code=2)
    try:
        with make_session_factory(engine)() as session:
            data = load_analysis_input(session, study)
    except StudyNotFoundError as exc:
        fail(str(exc), 2)
    finally:
        engine.dispose()
    return pilot_power(data, success_curve(data))
