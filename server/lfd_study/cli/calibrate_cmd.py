"""`lfd-study calibrate`: fit the synthetic participants to a stored consistency study.

Reads every relabelled demonstration of the study (teleoperated frames, their stored
states and the retroactive labels of the same frames), fits the teleoperation model
(per-axis noise, reaction delay) and the retroactive-label model (per-axis noise,
near-contact gain, replay lag, missing labels) of `supervisors.participants`, and writes
them as JSON that `lfd-study simulate --participants-model` reads. It then simulates a
consistency study with the fitted parameters from the study's own initial states and
prints its Pearson pair beside the observed one, the check that the fit explains the data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from lfd_study.cli.database import DbOption, StudyOption, fail, open_engine


def register(app: typer.Typer) -> None:
    """Add the `calibrate` command to `app`."""
    app.command("calibrate")(calibrate)


def calibrate(
    study: StudyOption,
    out: Annotated[
        Path, typer.Option("--out", help="Where to write the fitted parameters (JSON).")
    ] = Path("participants.json"),
    db: DbOption = None,
    seed: Annotated[int, typer.Option(help="Seed of the predictive-check simulation.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the written JSON.")] = False,
) -> None:
    """Fit teleoperation and retroactive-label models to consistency study STUDY."""
    import numpy as np

    from lfd_study.analysis.atomic import atomic_open
    from lfd_study.analysis.loader import StudyNotFoundError
    from lfd_study.analysis.replays import consistency_replays
    from lfd_study.db import make_session_factory
    from lfd_study.db import models as m
    from lfd_study.sim.state import SceneState
    from lfd_study.study.protocol import protocol_from_snapshot
    from lfd_study.study.sim_setup import world_config
    from lfd_study.supervisors import ScriptedSupervisor
    from lfd_study.supervisors.calibration import (
        ConsistencyTrajectory,
        consistency_pearson,
        label_bias,
        simulate_consistency,
    )
    from lfd_study.supervisors.calibration import calibrate as fit

    engine = open_engine(db, check_durability=False, code=2)
    try:
        with make_session_factory(engine)() as session:
            replays = consistency_replays(session, study)
            row = session.get(m.Study, study)
            assert row is not None  # consistency_replays checked it
            config = world_config(protocol_from_snapshot(dict(row.protocol_snapshot)).settings)
    except StudyNotFoundError as exc:
        fail(str(exc), 2)
    finally:
        engine.dispose()
    if not replays:
        fail(f"study {study} has no relabelled consistency demonstrations", 2)
    nan = (float("nan"), float("nan"))
    data = [
        ConsistencyTrajectory(
            r.participant,
            tuple(SceneState.from_json(s) for s in r.states),
            np.array(r.teleop, dtype=np.float64).reshape(-1, 2),
            np.array([nan if u is None else u for u in r.relabel], dtype=np.float64).reshape(-1, 2),
        )
        for r in replays
    ]
    supervisor = ScriptedSupervisor(config)
    result = fit(data, config, supervisor)
    by_participant: dict[str, list[SceneState]] = {}
    for trajectory in data:
        by_participant.setdefault(trajectory.participant, []).append(trajectory.states[0])
    simulated = simulate_consistency(
        config,
        supervisor,
        result.params,
        list(by_participant.values()),
        np.random.default_rng(seed),
    )
    observed_r = consistency_pearson(data)
    simulated_r = consistency_pearson(simulated)
    document: dict[str, Any] = {
        "params": result.params.to_json(),
        "per_participant": {k: v.to_json() for k, v in result.per_participant.items()},
        "fitted_from": {
            "study": study,
            "trajectories": result.n_trajectories,
            "teleop_frames": result.n_teleop_frames,
            "relabel_frames": result.n_relabel_frames,
            "intent": "the scripted supervisor's label of each stored state",
        },
        "check": {
            "observed_pearson": {"rotation": observed_r[0], "translation": observed_r[1]},
            "simulated_pearson": {"rotation": simulated_r[0], "translation": simulated_r[1]},
            "simulated_label_bias": dict(
                zip(("rotation", "extension"), label_bias(simulated), strict=True)
            ),
            "seed": seed,
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out) as handle:
        handle.write(json.dumps(document, indent=2, sort_keys=True) + "\n")
    if as_json:
        typer.echo(json.dumps(document, indent=2, sort_keys=True))
        return
    p = result.params
    typer.echo(
        f"study {study}: {result.n_trajectories} demonstrations, {result.n_teleop_frames} "
        f"frames, {result.n_relabel_frames} relabelled"
    )
    typer.echo(
        f"  teleop:  SD rotation {p.teleop.rotation_sd:.3f}, extension "
        f"{p.teleop.extension_sd:.3f}, reaction delay {p.teleop.delay_steps} steps"
    )
    typer.echo(
        f"  relabel: SD rotation {p.relabel.rotation_sd:.3f}, extension "
        f"{p.relabel.extension_sd:.3f}, near-contact gain {p.relabel.contact_gain:.2f}, "
        f"replay lag {p.relabel.lag_steps} steps, missing {p.relabel.missing_p:.3f}; "
        f"spread {p.spread:.3f}"
    )
    typer.echo(
        f"  Pearson rotation/translation: observed {observed_r[0]:.3f}/{observed_r[1]:.3f}, "
        f"simulated with the fit {simulated_r[0]:.3f}/{simulated_r[1]:.3f}"
    )
    typer.echo(f"wrote {out}")
