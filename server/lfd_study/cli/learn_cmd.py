"""`lfd-study learn-curve`: the paper's HC-vs-RC (and HG) learning curves offline, no database.

Writes `curves.csv` (one row per policy), `curves.png` (success vs demonstrations, mean ±
standard error over supervisors) and `summary.json` into `--out`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the `learn-curve` command to `app`."""
    app.command("learn-curve")(learn_curve)


def learn_curve(
    supervisors: Annotated[
        int, typer.Option("--supervisors", "-s", min=1, help="Synthetic supervisors (S).")
    ] = 3,
    out: Annotated[Path, typer.Option(help="Folder for curves.csv/png, summary.json.")] = Path(
        "learn-curve"
    ),
    preset: Annotated[str, typer.Option(help="Policy preset (fast, paper, linear).")] = "fast",
    hc_noise: Annotated[
        str,
        typer.Option(help="Teleoperation noise: none | gaussian:STD | random:P."),
    ] = "gaussian:0.1",
    rc_noise: Annotated[
        str,
        typer.Option(
            help="Retroactive label noise: none | gaussian:STD | random:P | "
            "retro:ANGLE_RAD,SHRINK,MISSING_P."
        ),
    ] = "gaussian:0.1",
    initial_demos: Annotated[int, typer.Option(min=1, help="m: initial HC demos.")] = 20,
    iterations: Annotated[int, typer.Option(min=0, help="K: DAgger iterations.")] = 2,
    rollouts: Annotated[int, typer.Option(min=1, help="n: rollouts per iteration.")] = 20,
    beta: Annotated[float, typer.Option(min=0.0, max=1.0, help="DAgger β mixing.")] = 0.0,
    retrain: Annotated[str, typer.Option(help="scratch (paper) | finetune.")] = "scratch",
    supervisor: Annotated[
        str,
        typer.Option(
            help="Synthetic supervisor: planning (re-plans every state, may retreat) | "
            "committed (keeps to its push, never retracts the arm) | committed-retract "
            "(committed, retracts straight towards its push when the tip is past it)."
        ),
    ] = "planning",
    arms: Annotated[
        str,
        typer.Option(help="Curves to draw, comma-separated: hc, rc, hg (HG-DAgger interventions)."),
    ] = "hc,rc",
    takeover_threshold: Annotated[
        float, typer.Option(help="HG: take over when intent and robot differ by more (norm).")
    ] = 0.6,
    reaction_steps: Annotated[
        int, typer.Option(min=0, help="HG: reaction delay before taking over (steps).")
    ] = 3,
    hand_back_threshold: Annotated[
        float, typer.Option(help="HG: the robot has recovered when it agrees within this.")
    ] = 0.3,
    recover_steps: Annotated[
        int, typer.Option(min=0, help="HG: hand back after this many agreeing steps.")
    ] = 4,
    seed: Annotated[int, typer.Option(help="Seed of states, noise and training.")] = 0,
    threads: Annotated[int, typer.Option(min=1, help="Torch threads.")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Train and evaluate HC, RC (and HG) policies for S synthetic supervisors; plot the curves."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from lfd_study.learning.baselines import held_out_baselines
    from lfd_study.learning.curve_report import (
        plot_curves,
        summarise,
        write_csv,
        write_summary,
    )
    from lfd_study.learning.curve_supervisors import SUPERVISORS
    from lfd_study.learning.curves import ARMS, CurveSettings, timed
    from lfd_study.supervisors.intervention import InterventionParams

    if retrain not in ("scratch", "finetune"):
        raise typer.BadParameter("retrain must be scratch or finetune", param_hint="--retrain")
    if supervisor not in SUPERVISORS:
        raise typer.BadParameter(f"use one of {SUPERVISORS}", param_hint="--supervisor")
    chosen = tuple(a.strip() for a in arms.split(",") if a.strip())
    if not chosen or any(a not in ARMS for a in chosen):
        raise typer.BadParameter(f"use a comma-separated subset of {ARMS}", param_hint="--arms")
    try:
        settings = CurveSettings(
            supervisors=supervisors,
            initial_demos=initial_demos,
            iterations=iterations,
            rollouts_per_iteration=rollouts,
            preset=preset,
            hc_noise=hc_noise,
            rc_noise=rc_noise,
            beta=beta,
            retrain="scratch" if retrain == "scratch" else "finetune",
            supervisor=SUPERVISORS[SUPERVISORS.index(supervisor)],
            seed=seed,
            threads=threads,
            arms=tuple(ARMS[ARMS.index(a)] for a in chosen),
            intervention=InterventionParams(
                threshold=takeover_threshold,
                delay_steps=reaction_steps,
                hand_back_threshold=hand_back_threshold,
                recover_steps=recover_steps,
            ),
        )
    except (ValueError, KeyError) as error:
        raise typer.BadParameter(str(error)) from None

    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} policies"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=as_json) as progress:
        task = progress.add_task("learning curves", total=None)

        def on_event(text: str, done: int, total: int) -> None:
            progress.update(task, description=text, completed=done, total=total)

        points, seconds = timed(settings, None, on_event)

    out.mkdir(parents=True, exist_ok=True)
    csv_path = write_csv(points, out / "curves.csv")
    summary = summarise(points)
    title = (
        f"{supervisors} synthetic {supervisor} supervisors, preset {preset}\n"
        f"HC noise {hc_noise}, RC noise {rc_noise}; mean ± SE"
    )
    if "hg" in chosen:
        title += f"; HG take-over > {takeover_threshold}"
    baselines = held_out_baselines().summary()
    png_path = plot_curves(summary, out / "curves.png", title, baselines)
    full = write_summary(settings, points, seconds, out / "summary.json", baselines)

    if as_json:
        keys = ("settings", "wall_seconds", "curves", "baselines")
        typer.echo(json.dumps({k: full[k] for k in keys}))
        return
    table = Table(title=f"Success on 30 held-out states ({seconds:.0f} s)")
    headers = ("algorithm", "demos", "success", "± SE", "stalled", "retreat")
    for header in (*headers, "Table I mm / rad", "ref. demos mm / rad", "visited mm / rad"):
        table.add_column(header, justify="right")
    for row in summary:
        table.add_row(
            row["algorithm"].upper(),
            str(row["n_demos"]),
            f"{row['success_mean']:.2f}",
            f"{row['success_se']:.2f}",
            f"{row['stalled_steps_mean']:.0f}",
            f"{row['retreat_fraction_mean']:.3f}",
            *(
                f"{row[f'{p}translation_mm_mean']:.2f} / {row[f'{p}rotation_rad_mean']:.4f}"
                for p in ("", "reference_", "visited_")
            ),
        )
    Console().print(table)
    for row in summary:
        if row["algorithm"] == "hg" and not math.isnan(row["intervention_rate_mean"]):
            typer.echo(
                f"HG @ {row['n_demos']}: the person drove {row['intervention_rate_mean']:.2f} "
                f"± {row['intervention_rate_se']:.2f} of the steps added last, take-overs of "
                f"{row['intervention_mean_steps_mean']:.1f} steps on average"
            )
    typer.echo(
        f"baselines on the same states ({baselines['state_set_version']}): supervisor "
        f"{baselines['supervisor']:.2f}, best constant {baselines['best_constant']:.2f} "
        f"{baselines['best_constant_control']}, random {baselines['random']:.2f}"
    )
    typer.echo(f"wrote {csv_path}, {png_path}, {out / 'summary.json'}")
