"""A hypothesis state machine throws study-flow calls at the engine in any order.

Whatever the order — stale phase indices, unknown ids, resends, steps for finished
trajectories — the engine answers or raises an AppError (never anything else), the
participant's place only moves forward, and stored steps stay contiguous per trajectory.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study

from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import Participant, Step
from lfd_study.study import repository as repo
from lfd_study.study.consent import give_consent
from lfd_study.study.errors import AppError
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.kernel.trajectories import TrajectoryInfo
from lfd_study.study.labelling import record_label
from lfd_study.study.progress import complete_phase
from lfd_study.study.rollouts import plan_robot_rollout
from lfd_study.study.tasks import get_current_task
from lfd_study.study.teleop import decide_trajectory, finish_trajectory, start_trajectory

controls = st.tuples(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2))
indices = st.one_of(st.just("current"), st.integers(min_value=-1, max_value=6))


REACHED: set[int] = set()


class StudyFlow(RuleBasedStateMachine):
    factory: sessionmaker[Session]

    @initialize()
    def enrol(self) -> None:
        _, (e, _) = make_study(self.factory, protocol_file="tiny.yaml")
        self.pid = e.participant_id
        self.trajectories: list[int] = [424242]  # plus one that does not exist
        self.last_phase = 0

    def _index(self, index: int | str) -> int:
        if index != "current":
            return int(index)
        with self.factory() as s:
            participant = s.get(Participant, self.pid)
            assert participant is not None
            return participant.phase_index

    def _call(self, fn: object, *args: object, **kwargs: object) -> object:
        try:
            with unit_of_work(self.factory) as s:
                return fn(s, *args, **kwargs)  # type: ignore[operator]
        except AppError:
            return None

    @rule()
    def look(self) -> None:
        self._call(get_current_task, self.pid)

    @rule(index=indices, version=st.sampled_from(["t1", "t0"]))
    def consent(self, index: int | str, version: str) -> None:
        self._call(give_consent, self.pid, self._index(index), version)

    @rule(index=indices)
    def start(self, index: int | str) -> None:
        info = self._call(start_trajectory, self.pid, self._index(index))
        if isinstance(info, TrajectoryInfo):
            self.trajectories.append(info.trajectory_id)

    @rule(data=st.data(), n=st.integers(1, 4), offset=st.integers(-3, 2), control=controls)
    def steps(self, data: st.DataObject, n: int, offset: int, control: tuple[float, float]) -> None:
        tid = data.draw(st.sampled_from(self.trajectories[-2:] + self.trajectories[:1]))
        with self.factory() as s:
            top = repo.max_step_t(s, tid)
        start = max(0, (-1 if top is None else top) + 1 + offset)
        batch = [StepIn(t=start + i, state={"t": start + i}, control=control) for i in range(n)]
        self._call(record_steps, tid, batch)

    @rule()
    def well_behaved_consent(self) -> None:
        self._call(give_consent, self.pid, self._index("current"), "t1")

    @rule()
    def well_behaved_demo(self) -> None:
        self._demo(success=True)

    @rule()
    def failed_demo(self) -> None:
        self._demo(success=False)

    def _demo(self, success: bool) -> None:
        """What a browser does: start, a few steps, finish — on the current phase."""
        info = self._call(start_trajectory, self.pid, self._index("current"))
        if not isinstance(info, TrajectoryInfo):
            return
        self.trajectories.append(info.trajectory_id)
        steps = [StepIn(t=info.next_t + i, state={"t": i}, control=(0.1, 0.2)) for i in range(3)]
        self._call(record_steps, info.trajectory_id, steps)
        self._call(finish_trajectory, info.trajectory_id, success=success)

    @rule(data=st.data(), success=st.booleans())
    def finish(self, data: st.DataObject, success: bool) -> None:
        self._call(finish_trajectory, data.draw(st.sampled_from(self.trajectories)),
                   success=success)  # fmt: skip

    @rule(data=st.data(), redo=st.booleans())
    def decide(self, data: st.DataObject, redo: bool) -> None:
        self._call(decide_trajectory, data.draw(st.sampled_from(self.trajectories)),
                   redo=redo)  # fmt: skip

    @rule(data=st.data(), t=st.integers(-1, 5), control=controls, revision=st.integers(0, 3))
    def label(
        self, data: st.DataObject, t: int, control: tuple[float, float], revision: int
    ) -> None:
        tid = data.draw(st.sampled_from(self.trajectories))
        self._call(record_label, tid, t, *control, revision=revision)

    @rule(index=indices)
    def plan_rollout(self, index: int | str) -> None:
        self._call(plan_robot_rollout, self.pid, self._index(index))

    @rule(index=indices)
    def complete(self, index: int | str) -> None:
        self._call(complete_phase, self.pid, self._index(index))

    @invariant()
    def place_only_moves_forward_and_steps_are_contiguous(self) -> None:
        if not hasattr(self, "pid"):
            return
        with self.factory() as s:
            participant = s.get(Participant, self.pid)
            assert participant is not None
            assert participant.phase_index >= self.last_phase
            self.last_phase = participant.phase_index
            REACHED.add(participant.phase_index)
            for tid in self.trajectories:
                ts = s.scalars(select(Step.t).where(Step.trajectory_id == tid).order_by(Step.t))
                ts_list = list(ts)
                assert ts_list == list(range(len(ts_list)))


def test_study_flow_machine(tmp_path: Path, sqlite_template: Path) -> None:
    from tests.conftest import _copy_sqlite

    path = tmp_path / "flow.sqlite3"
    _copy_sqlite(sqlite_template, path)
    eng = make_engine(f"sqlite:///{path}")
    StudyFlow.factory = make_session_factory(eng)
    try:
        runner = StudyFlow.TestCase
        runner.settings = settings(
            max_examples=20,
            stateful_step_count=40,
            deadline=None,
            derandomize=True,  # a fixed exploration, so the coverage check below is stable
            database=None,
            suppress_health_check=[HealthCheck.too_slow],
        )
        runner().runTest()
    finally:
        eng.dispose()
    assert max(REACHED) >= 2, REACHED  # the machine got past consent and the first demos
