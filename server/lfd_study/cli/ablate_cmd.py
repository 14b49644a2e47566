"""`lfd-study ablate`: what drives the RC gap, one controlled change per cell.

Writes into `--out`, after every measured policy: `points.csv` (one row per policy),
`ablation.csv` and `ablation.md` (the per-cell table) and `ablation.png` (the figure), so
that an interrupted run still leaves a usable table. `docs/ablation.md` reads them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the `ablate` command to `app`."""
    app.command("ablate")(ablate)


def ablate(
    out: Annotated[Path, typer.Option(help="Folder for the table, figure and points.")] = Path(
        "ablation"
    ),
    cells: Annotated[
        str,
        typer.Option(
            help="Comma-separated cells (default: baseline, committed, bins, "
            "committed+bins, state-mlp). Also: rich-view, beta-0.5, finetune, epochs-25, "
            "early-stop, 64px, epochs-100, 125px, 250px (GPU only)."
        ),
    ] = "",
    seeds: Annotated[
        int, typer.Option(min=1, help="Training streams per cell (learn-curve's supervisors).")
    ] = 2,
    initial_demos: Annotated[int, typer.Option(min=1, help="m: initial HC demos.")] = 20,
    iterations: Annotated[int, typer.Option(min=0, help="K: DAgger iterations.")] = 2,
    rollouts: Annotated[int, typer.Option(min=1, help="n: rollouts per iteration.")] = 20,
    threads: Annotated[int, typer.Option(min=1, help="Torch threads.")] = 1,
    from_points: Annotated[
        str,
        typer.Option(
            help="Run nothing: merge these comma-separated points.csv files (of runs on the "
            "same state set) into one table and figure in --out."
        ),
    ] = "",
) -> None:
    """Run noiseless HC-vs-RC curves per cell; write the table and the figure."""
    import time

    from rich.console import Console

    from lfd_study.learning.ablation import (
        DEFAULT_CELLS,
        AblationSettings,
        read_points,
        run_ablation,
        write_points,
    )
    from lfd_study.learning.ablation_report import markdown_table, write_report
    from lfd_study.learning.training import torch_threads

    chosen = tuple(c.strip() for c in cells.split(",") if c.strip()) or DEFAULT_CELLS
    try:
        settings = AblationSettings(
            cells=chosen,
            seeds=seeds,
            initial_demos=initial_demos,
            iterations=iterations,
            rollouts_per_iteration=rollouts,
            threads=threads,
        )
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    console = Console(stderr=True)
    counts = [initial_demos + k * rollouts for k in range(iterations + 1)]
    title = (
        f"noiseless HC vs RC, {seeds} seeds, demos {'/'.join(map(str, counts))}; "
        "one change per cell; mean ± SE"
    )
    if from_points:
        merged = [r for p in from_points.split(",") if p.strip() for r in read_points(Path(p))]
        write_points(merged, out / "points.csv")
        typer.echo(markdown_table(write_report(merged, out, title)))
        return
    started = time.perf_counter()
    last_line = [""]

    def on_event(text: str) -> None:
        line = f"{time.perf_counter() - started:6.0f} s  {text}"
        # Epoch ticks overwrite each other; everything else stays on screen.
        if "epoch" in text:
            console.print(line, end="\r", highlight=False)
        else:
            console.print(line, highlight=False)
        last_line[0] = text

    def on_rows(rows: list[object]) -> None:
        from lfd_study.learning.ablation import AblationRow

        done = [r for r in rows if isinstance(r, AblationRow)]
        write_points(done, out / "points.csv")
        write_report(done, out, title)

    out.mkdir(parents=True, exist_ok=True)
    with torch_threads(threads):
        rows = run_ablation(settings, on_event=on_event, on_rows=on_rows)  # type: ignore[arg-type]
    summary = write_report(rows, out, title)
    typer.echo(markdown_table(summary))
    typer.echo(
        f"{time.perf_counter() - started:.0f} s; wrote {out / 'points.csv'}, "
        f"{out / 'ablation.csv'}, {out / 'ablation.md'}, {out / 'ablation.png'}"
    )
