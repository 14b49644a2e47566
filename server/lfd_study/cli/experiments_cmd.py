"""`lfd-study experiments NAME`: the paper's simulation experiments (grid world, point mass, DAG).

Each command writes NAME.csv and NAME.png under `--out`, shows a progress bar on stderr and
prints a summary (a rich table, or JSON on stdout with `--json`, for scripts). Experiment
modules are imported inside the commands so that `--help` stays instant.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

SeedOpt = Annotated[int, typer.Option(help="Seed of the experiment's root generator.")]
QuickOpt = Annotated[bool, typer.Option("--quick", help="A small run for tests and smoke checks.")]
OutOpt = Annotated[Path, typer.Option("--out", help="Folder for the CSV and the PNG.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the summary as JSON on stdout.")]

DEFAULT_OUT = Path("out/experiments")


def register(app: typer.Typer) -> None:
    """Add the `experiments` group to `app`."""
    group = typer.Typer(
        name="experiments",
        help="Reproduce the paper's simulation experiments (sections IV-A, IV-B and V).",
        no_args_is_help=True,
    )
    group.command("gridworld")(gridworld)
    group.command("pointmass")(pointmass)
    group.command("dag")(dag)
    app.add_typer(group)


@contextmanager
def _progress(label: str, total: int) -> Iterator[Callable[[int], None]]:
    """A rich bar on stderr, so that `--json` output on stdout stays parseable."""
    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task(label, total=total)
        yield lambda n: progress.advance(task, n)


def _report(name: str, summary: dict[str, object], paths: dict[str, Path], as_json: bool) -> None:
    summary = {"experiment": name, **summary, "outputs": {k: str(p) for k, p in paths.items()}}
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    table = Table(title=f"experiments {name}", show_header=True)
    table.add_column("key")
    table.add_column("value")
    for key, value in summary.items():
        table.add_row(key, json.dumps(value) if isinstance(value, dict | list) else str(value))
    Console().print(table)


def gridworld(
    seed: SeedOpt = 0,
    environments: Annotated[int | None, typer.Option(help="Random environments (100).")] = None,
    max_demos: Annotated[
        int | None, typer.Option(help="Largest amount of data (30 demos).")
    ] = None,
    quick: QuickOpt = False,
    out: OutOpt = DEFAULT_OUT,
    as_json: JsonOpt = False,
) -> None:
    """Section IV-A: HC vs RC with a linear SVM, a depth-100 tree and noisy labels."""
    from dataclasses import replace

    from lfd_study.experiments import gridworld as gw

    config = gw.GridExperimentConfig.quick() if quick else gw.GridExperimentConfig()
    if environments is not None:
        config = replace(config, environments=environments)
    if max_demos is not None:
        counts = (*(c for c in config.demo_counts if c < max_demos), max_demos)
        config = replace(config, demo_counts=counts)
    start = time.perf_counter()
    with _progress("grid world environments", config.environments) as advance:
        result = gw.run_gridworld(config, np.random.default_rng(seed), advance)
    paths = gw.write_outputs(result, out)
    summary = {"seed": seed, **result.summary(), "wall_s": round(time.perf_counter() - start, 2)}
    _report("gridworld", summary, paths, as_json)


def pointmass(
    seed: SeedOpt = 0,
    trials: Annotated[int | None, typer.Option(help="Independent trials (200).")] = None,
    iterations: Annotated[
        int | None, typer.Option(help="RC iterations / extra HC demos (20).")
    ] = None,
    eval_rollouts: Annotated[
        int | None, typer.Option(help="Evaluation rollouts per checkpoint (20).")
    ] = None,
    quick: QuickOpt = False,
    out: OutOpt = DEFAULT_OUT,
    as_json: JsonOpt = False,
) -> None:
    """Section IV-B: a two-region point mass where RC fails to converge and HC does not."""
    from dataclasses import replace

    from lfd_study.experiments import pointmass as pm

    config = pm.PointMassExperimentConfig.quick() if quick else pm.PointMassExperimentConfig()
    config = replace(
        config,
        trials=trials or config.trials,
        iterations=iterations if iterations is not None else config.iterations,
        eval_rollouts=eval_rollouts or config.eval_rollouts,
    )
    start = time.perf_counter()
    with _progress("point-mass trials", config.trials) as advance:
        result = pm.run_pointmass(config, np.random.default_rng(seed), advance)
    paths = pm.write_outputs(result, out)
    summary = {"seed": seed, **result.summary(), "wall_s": round(time.perf_counter() - start, 2)}
    _report("pointmass", summary, paths, as_json)


def dag(
    seed: SeedOpt = 0,
    seeds: Annotated[int | None, typer.Option(help="Runs per m (2000).")] = None,
    max_m: Annotated[int | None, typer.Option(help="Largest number of initial demos (20).")] = None,
    iterations: Annotated[
        int | None, typer.Option(help="RC iterations after the m demos (20).")
    ] = None,
    mu: Annotated[float | None, typer.Option(help="Slip probability at the root (0.25).")] = None,
    quick: QuickOpt = False,
    out: OutOpt = DEFAULT_OUT,
    as_json: JsonOpt = False,
) -> None:
    """Section V: how often RC locks onto the wrong policy, next to the theorem's bound."""
    from dataclasses import replace

    from lfd_study.experiments import dag as dg

    config = dg.DagExperimentConfig.quick() if quick else dg.DagExperimentConfig()
    config = replace(
        config,
        seeds=seeds or config.seeds,
        max_initial_demos=max_m or config.max_initial_demos,
        iterations=iterations if iterations is not None else config.iterations,
        mu=mu if mu is not None else config.mu,
    )
    start = time.perf_counter()
    with _progress("DAG: values of m", config.max_initial_demos) as advance:
        result = dg.run_dag(config, np.random.default_rng(seed), advance)
    paths = dg.write_outputs(result, out)
    summary = {"seed": seed, **result.summary(), "wall_s": round(time.perf_counter() - start, 2)}
    _report("dag", summary, paths, as_json)
