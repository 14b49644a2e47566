"""Label t belongs to the state shown at frame t, for every robot rollout the engine stores.

A synthetic participant with noise-free labels completes the pilot through the real engine
path (plans, the server's robots, stored steps, labels, training jobs). For every stored
robot rollout, step t's state must be what executing the first t stored controls from the
trajectory's initial state gives (the frame the participant is shown at step t), and label
t must be the supervisor's label of exactly that state. An off-by-one between the
rollout's states and its controls or labels fails here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, simulation

from lfd_study.db import unit_of_work
from lfd_study.db.models import Driver, Trajectory
from lfd_study.sim.rollout import replay
from lfd_study.sim.state import SceneState
from lfd_study.study import repository as repo
from lfd_study.study.simulate import SyntheticParticipant
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.worker import WorkerContext, background_worker
from lfd_study.supervisors import ScriptedSupervisor
from lfd_study.supervisors.participants import ParticipantParams, RelabelParams, TeleopParams

#: An unsteady hand, but retroactive labels without noise, lag or gaps: the supervisor's own.
EXACT_LABELS = ParticipantParams(
    TeleopParams(0.1, 0.1, 2), RelabelParams(0.0, 0.0, 0.0, 0, 0.0), spread=0.0
)


def test_every_stored_robot_rollout_labels_the_state_shown_at_each_frame(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    _, (enrolment,) = make_study(factory, n=1)
    participant = SyntheticParticipant(
        enrolment.participant_id,
        enrolment.code,
        enrolment.block_order,
        EXACT_LABELS,
        np.random.default_rng(4),
    )
    sim = simulation(factory)
    ctx = WorkerContext(factory, FeatureRidgeBackend(), policy_dir, lease_s=10)
    with background_worker(ctx):
        sim.run([participant], poll_s=0.05, timeout_s=300)
    supervisor = ScriptedSupervisor(sim.config)
    kinds: dict[str, int] = {}
    labelled = 0
    with unit_of_work(factory) as s:
        trajectories = s.scalars(select(Trajectory).order_by(Trajectory.id)).all()
        for traj in trajectories:
            steps = repo.trajectory_steps(s, traj.id)
            if not steps or steps[0].driver != Driver.ROBOT:
                continue
            kinds[traj.kind.value] = kinds.get(traj.kind.value, 0) + 1
            assert [st.t for st in steps] == list(range(len(steps)))
            controls = [(st.control_rotation, st.control_extension) for st in steps]
            shown = replay(sim.config, SceneState.from_json(traj.initial_state), controls)
            for t, step in enumerate(steps):
                assert SceneState.from_json(step.state) == shown.states[t], (traj.kind, t)
            labels = repo.latest_labels(s, traj.id)
            for t, label in labels.items():
                want = supervisor.select_action(shown.states[t])
                assert (label.rotation, label.extension) == (want[0], want[1]), (traj.kind, t)
            labelled += len(labels)
    # The pilot shows the robot (watch), has a practice rollout and RC rollouts of θ_k.
    assert set(kinds) == {"watch_robot", "practice_rc", "rc_rollout"}
    assert labelled > 0
