"""`lfd-study sim`: run the scripted supervisor on the benchmark states.

Prints the success rate and the simulation speed; can write a colour video or a single
frame of one episode (for the README and for eyeballing the supervisor). `--baselines`
prints instead what the supervisor, the best constant control and a random policy achieve
on the held-out states of a state set (`learning.baselines`, cached), with the set's
realised spread next to its parameters (`sim.spread`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from lfd_study.sim.config import WorldConfig
    from lfd_study.sim.rollout import Rollout
    from lfd_study.sim.state import SceneState


def register(app: typer.Typer) -> None:
    """Add the `sim` command to `app`."""
    app.command("sim")(sim)


def sim(
    episodes: Annotated[
        int, typer.Option("--episodes", "-n", min=1, help="Benchmark states to run (max 200).")
    ] = 200,
    horizon: Annotated[
        int | None, typer.Option(help="Steps per episode (default: config).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    video: Annotated[Path | None, typer.Option(help="Write an mp4 of one episode here.")] = None,
    png: Annotated[Path | None, typer.Option(help="Write one frame (PNG) here.")] = None,
    episode: Annotated[int, typer.Option(help="Which episode --video/--png show.")] = 0,
    frame: Annotated[int, typer.Option(help="Which step --png shows (-1: the last).")] = -1,
    size: Annotated[int, typer.Option(help="Video/PNG size in pixels.")] = 512,
    baselines: Annotated[
        bool,
        typer.Option(
            "--baselines",
            help="Print supervisor, best constant and random success on the held-out states.",
        ),
    ] = False,
    state_set: Annotated[
        str | None, typer.Option(help="Initial-state set version (default: the current one).")
    ] = None,
    training: Annotated[
        int,
        typer.Option(min=0, help="With --baselines: also this many training states (stream 0)."),
    ] = 0,
    recompute: Annotated[
        bool, typer.Option(help="With --baselines: ignore cached figures.")
    ] = False,
) -> None:
    """Run the scripted supervisor on the benchmark states and report its success rate."""
    from rich.console import Console
    from rich.progress import Progress

    from lfd_study.sim.config import WorldConfig
    from lfd_study.sim.initial_states import benchmark_states
    from lfd_study.sim.rollout import rollout
    from lfd_study.sim.state_sets import state_set as spec_of
    from lfd_study.supervisors import ScriptedSupervisor

    config = WorldConfig() if horizon is None else WorldConfig(horizon=horizon)
    try:
        version = spec_of(state_set).version
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    if baselines:
        _print_baselines(config, version, training, recompute=recompute, as_json=as_json)
        return
    states = benchmark_states(config, version=version)[:episodes]
    supervisor = ScriptedSupervisor(config)
    results = []
    started = time.perf_counter()
    with Progress(console=Console(stderr=True), transient=as_json) as progress:
        task = progress.add_task("supervisor episodes", total=len(states))
        for state in states:
            results.append(rollout(supervisor, config, state))
            progress.advance(task)
    elapsed = time.perf_counter() - started

    steps = sum(r.steps for r in results)
    successes = sum(r.success for r in results)
    report = {
        "episodes": len(results),
        "successes": successes,
        "success_rate": successes / len(results),
        "mean_steps": steps / len(results),
        "horizon": config.horizon,
        "steps_per_s": steps / elapsed if elapsed > 0 else 0.0,
        "state_set_version": version,
        "failed_episodes": [i for i, r in enumerate(results) if not r.success],
    }
    if not 0 <= episode < len(results):
        raise typer.BadParameter(f"--episode must be in [0, {len(results)})")
    shown = results[episode]
    if video is not None:
        _write_video(video, shown, config, size)
        report["video"] = str(video)
    if png is not None:
        _write_png(png, shown.states[frame], config, size)
        report["png"] = str(png)

    if as_json:
        typer.echo(json.dumps(report))
    else:
        console = Console()
        console.print(
            f"success {successes}/{len(results)} = [bold]{report['success_rate']:.3f}[/bold]"
            f"  mean steps {report['mean_steps']:.1f}/{config.horizon}"
            f"  supervisor+sim {report['steps_per_s']:.0f} steps/s"
        )


def _print_baselines(
    config: WorldConfig, version: str, training: int, *, recompute: bool, as_json: bool
) -> None:
    from rich.console import Console

    from lfd_study.learning.baselines import compute_baselines, held_out_baselines
    from lfd_study.sim.initial_states import held_out_states, training_states
    from lfd_study.sim.spread import realised_spread
    from lfd_study.sim.state_sets import state_set

    started = time.perf_counter()
    held_out = held_out_baselines(config, version=version, recompute=recompute)
    spec = state_set(version)
    report: dict[str, object] = {
        "state_set_version": version,
        "held_out": held_out.summary(),
        "held_out_spread": realised_spread(config, held_out_states(config, version=version), spec),
    }
    if training:
        states = training_states(config, 0, training, version=version)
        label = f"training stream 0, first {training}"
        report["training"] = compute_baselines(
            config, states, version=version, label=label
        ).summary()
        report["training_spread"] = realised_spread(config, states, spec)
    report["seconds"] = time.perf_counter() - started
    if as_json:
        typer.echo(json.dumps(report))
        return
    console = Console()
    for key in ("held_out", "training"):
        if key in report:
            line = report[key]
            assert isinstance(line, dict)
            console.print(
                f"{version} {line['states']}: supervisor {line['supervisor']:.3f}  "
                f"best constant {line['best_constant']:.3f} at "
                f"{line['best_constant_control']}  random {line['random']:.3f}"
            )


def _bgr(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    import cv2
    import numpy as np

    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2BGR), dtype=np.uint8)


def _write_video(path: Path, result: Rollout, config: WorldConfig, size: int) -> None:
    import cv2

    from lfd_study.sim.render import render_color

    path.parent.mkdir(parents=True, exist_ok=True)
    fourcc = cv2.VideoWriter.fourcc(*"mp4v")
    writer = cv2.VideoWriter(str(path), fourcc, config.control_hz, (size, size))
    if not writer.isOpened():
        raise typer.BadParameter(f"cannot write a video to {path}")
    try:
        for state in result.states:
            writer.write(_bgr(render_color(state, config, size)))
    finally:
        writer.release()


def _write_png(path: Path, state: SceneState, config: WorldConfig, size: int) -> None:
    import cv2

    from lfd_study.sim.render import render_color

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), _bgr(render_color(state, config, size))):
        raise typer.BadParameter(f"cannot write an image to {path}")
