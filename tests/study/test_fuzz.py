"""No input to the engine's write path raises anything but an AppError (never a 500)."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import Label, Step
from lfd_study.study.errors import AppError
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.labelling import record_label
from lfd_study.study.teleop import start_trajectory

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
)
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=8)),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=5), children, max_size=3)
    ),
    max_leaves=8,
)


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    t=st.one_of(st.integers(min_value=-5, max_value=60), st.booleans(), st.floats()),
    state=st.one_of(json_values, st.text(max_size=20)),
    control=st.one_of(st.tuples(numbers, numbers), st.lists(numbers, max_size=3), numbers),
    driver=st.sampled_from(["human", "robot", "", "HUMAN"]),
    label=st.tuples(numbers, numbers, st.integers(min_value=-2, max_value=5)),
)
def test_garbage_is_refused_cleanly(
    fuzz_trajectory: tuple[sessionmaker[Session], int],
    t: object,
    state: object,
    control: object,
    driver: str,
    label: tuple[object, object, int],
) -> None:
    factory, tid = fuzz_trajectory
    step = StepIn(t=t, state=state, control=control, driver=driver)  # type: ignore[arg-type]
    try:
        with unit_of_work(factory) as s:
            record_steps(s, tid, [step])
    except AppError:
        pass
    try:
        with unit_of_work(factory) as s:
            record_label(s, tid, t, label[0], label[1], revision=label[2])  # type: ignore[arg-type]
    except AppError:
        pass
    with unit_of_work(factory) as s:
        controls = s.execute(select(Step.control_rotation, Step.control_extension)).all()
        assert all(math.isfinite(a) and abs(a) <= 1 for row in controls for a in row)
        assert s.scalar(select(func.count()).select_from(Label)) == 0  # HC steps take no labels


@pytest.fixture
def fuzz_trajectory(factory: sessionmaker[Session]) -> tuple[sessionmaker[Session], int]:
    _, (e, _) = make_study(factory, protocol_file="tiny.yaml")
    task = walk_to(factory, synthetic(e), "hc_demos", "tiny.yaml")
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
    return factory, info.trajectory_id
