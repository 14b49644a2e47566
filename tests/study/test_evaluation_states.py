"""Policies are evaluated on exactly the held-out states of their study's state set.

A planted-bug audit found that evaluating on the training states instead passed every
test (the only check counted 30 evaluations): here the backend records the states each
evaluation job hands it, and they must be the simulator's held-out set, in order, for the
study's state-set version — and none of them a state the participant trained from.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, simulation, synthetic

from lfd_study.db import unit_of_work
from lfd_study.db.models import Evaluation, Job, JobKind, Policy, Trajectory
from lfd_study.sim.initial_states import HELD_OUT_SET, STATE_SET_VERSION, held_out_states
from lfd_study.study import repository as repo
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sim_setup import world_config
from lfd_study.study.training.backends import EpisodeResult, FeatureRidgeBackend
from lfd_study.study.worker import WorkerContext, run_one


class RecordingBackend(FeatureRidgeBackend):
    """The ridge learner, remembering the states and settings of every evaluation."""

    def __init__(self) -> None:
        super().__init__()
        self.evaluated: list[tuple[list[str], Settings]] = []

    def evaluate(
        self, weights: Path, *, preset: str, states: Sequence[str], settings: Settings
    ) -> list[EpisodeResult]:
        self.evaluated.append((list(states), settings))
        return super().evaluate(weights, preset=preset, states=states, settings=settings)


def test_evaluation_jobs_run_exactly_the_held_out_set(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    study_id, (e, _) = make_study(factory, protocol_file="tiny.yaml")
    p = synthetic(e)
    sim = simulation(factory, "tiny.yaml")
    for _ in range(100):
        with unit_of_work(factory) as s:
            if s.scalars(select(Job)).first() is not None:
                break
        assert sim.step(p)
    backend = RecordingBackend()
    ctx = WorkerContext(factory, backend, policy_dir, lease_s=5)
    while run_one(ctx, "w") is not None:
        pass

    assert backend.evaluated, "no evaluation job ran"
    with unit_of_work(factory) as s:
        study = repo.get_study(s, study_id)
        assert study is not None
        assert study.state_set_version == STATE_SET_VERSION
        trained_from = {
            t.initial_state
            for t in s.scalars(
                select(Trajectory).where(Trajectory.participant_id == e.participant_id)
            )
        }
        evaluations = s.scalars(select(Evaluation).order_by(Evaluation.state_index)).all()
        eval_jobs = s.scalars(select(Job).where(Job.kind == JobKind.EVALUATE_POLICY)).all()
        policies = s.scalars(select(Policy)).all()
    assert len(backend.evaluated) == len(eval_jobs)
    for states, settings in backend.evaluated:
        expected = [state.to_json() for state in held_out_states(world_config(settings))]
        assert states == expected
        assert not set(states) & trained_from
    assert {ev.evaluation_set for ev in evaluations} == {HELD_OUT_SET}
    for policy in policies:
        rows = [ev.state_index for ev in evaluations if ev.policy_id == policy.id]
        assert rows == list(range(len(expected)))
