"""Helpers shared by the store's tests: a pilot study and walking a participant forward."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS

from lfd_study.db import unit_of_work
from lfd_study.db.models import Label, Step, Trajectory
from lfd_study.study.enrolment import Enrolment, create_study, enrol
from lfd_study.study.kernel.steps import StepIn
from lfd_study.study.protocol import Protocol, load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import Simulation, SyntheticParticipant
from lfd_study.study.tasks import Task, get_current_task
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors.participants import ParticipantParams

TEST_PROTOCOLS = Path(__file__).with_name("protocols")
#: A minimal scene as a stored step's state (the store checks JSON, not physics).
STATE = {"step": 0, "robot": {"rotation": 0.0}, "objects": []}


def store_counts(s: Session) -> tuple[int, int, int]:
    """Steps, labels and trajectories stored: unchanged after any refused write."""
    return (
        s.scalar(select(func.count()).select_from(Step)) or 0,
        s.scalar(select(func.count()).select_from(Label)) or 0,
        s.scalar(select(func.count()).select_from(Trajectory)) or 0,
    )


def step_in(t: int, rot: float = 0.1, ext: float = -0.2, state: dict | None = None) -> StepIn:  # type: ignore[type-arg]
    return StepIn(t=t, state=state or {**STATE, "step": t}, control=(rot, ext))


def protocol_path(name: str) -> Path:
    """A shipped protocol, or one of the tests' own (tests/study/protocols)."""
    own = TEST_PROTOCOLS / name
    return own if own.is_file() else PROTOCOLS / name


def pilot_protocol() -> tuple[Protocol, str]:
    return load_protocol(PROTOCOLS / "pilot.yaml")


def make_study(
    factory: sessionmaker[Session], n: int = 2, protocol_file: str = "pilot.yaml"
) -> tuple[int, list[Enrolment]]:
    protocol, source = load_protocol(protocol_path(protocol_file))
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, source)
        enrolments = enrol(s, study.id, n)
        return study.id, enrolments


def synthetic(enrolment: Enrolment, seed: int = 0) -> SyntheticParticipant:
    rng = np.random.default_rng(seed)
    return SyntheticParticipant(
        enrolment.participant_id,
        enrolment.code,
        enrolment.block_order,
        ParticipantParams().draw(rng),
        rng,
    )


def simulation(factory: sessionmaker[Session], protocol_file: str = "pilot.yaml") -> Simulation:
    protocol, _ = load_protocol(protocol_path(protocol_file))
    return Simulation(
        factory, SimRuntime(FeatureRidgeBackend(), LocalWeights(factory)), protocol.settings
    )


def walk_to(
    factory: sessionmaker[Session],
    participant: SyntheticParticipant,
    phase_kind: str,
    protocol_file: str = "pilot.yaml",
    max_tasks: int = 200,
) -> Task:
    """Let the synthetic participant work until the current phase is of `phase_kind`."""
    sim = simulation(factory, protocol_file)
    for _ in range(max_tasks):
        with unit_of_work(factory) as s:
            task = get_current_task(s, participant.participant_id)
        if task.phase_kind == phase_kind:
            return task
        if not sim.step(participant):
            raise AssertionError(f"participant waits for training before {phase_kind}")
    raise AssertionError(f"never reached {phase_kind}")
