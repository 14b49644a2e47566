"""Re-simulate a stored trajectory and check that it reproduces the stored states exactly.

A dataset user can trust an export only if the stored states are what the simulator does
with the stored controls. The world is deterministic and `SceneState` JSON round-trips
floats exactly, so a replay from the trajectory's initial state through `sim.rollout.replay`
must give, bit for bit, every stored state: step t's state is the state after the first t
controls. Any difference is reported with the first step at which it appears.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from lfd_study.db import models as m
from lfd_study.sim.rollout import replay
from lfd_study.sim.state import SceneState
from lfd_study.study.errors import NotFound
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.sim_setup import world_config


@dataclass(frozen=True)
class ReplayCheck:
    """The outcome of one replay: `mismatches` lists the steps whose state differs."""

    trajectory_id: int
    steps: int
    mismatches: tuple[int, ...]
    initial_state_matches: bool
    stored_success: bool | None
    replayed_success: bool

    @property
    def exact(self) -> bool:
        return self.initial_state_matches and not self.mismatches


def check_replay(session: Session, trajectory_id: int) -> ReplayCheck:
    """Replay trajectory `trajectory_id` from its initial state with its stored controls."""
    traj = session.get(m.Trajectory, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    participant = session.get(m.Participant, traj.participant_id)
    assert participant is not None
    study = session.get(m.Study, participant.study_id)
    assert study is not None
    config = world_config(study_protocol(study).settings)
    rows = session.execute(
        select(m.Step.t, m.Step.state, m.Step.control_rotation, m.Step.control_extension)
        .where(m.Step.trajectory_id == trajectory_id)
        .order_by(m.Step.t)
    ).all()
    initial = SceneState.from_json(traj.initial_state)
    if not rows:
        return ReplayCheck(trajectory_id, 0, (), True, traj.success, False)
    if [t for t, *_ in rows] != list(range(len(rows))):
        raise NotFound(f"trajectory {trajectory_id} has gaps in its stored steps")
    controls = np.array([[r, e] for _, _, r, e in rows], dtype=np.float64)
    run = replay(config, initial, controls)
    mismatches = tuple(
        t
        for t, state, _, _ in rows
        if run.states[t].to_json() != SceneState.from_json(state).to_json()
    )
    return ReplayCheck(
        trajectory_id=trajectory_id,
        steps=len(rows),
        mismatches=mismatches,
        initial_state_matches=initial.to_json() == SceneState.from_json(rows[0][1]).to_json(),
        stored_success=traj.success,
        replayed_success=run.success,
    )
