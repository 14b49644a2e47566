"""The intervention condition (hg_iterations) through the engine: three synthetic
participants take the first three balanced orders (every block once in every position);
HG rollouts store who drove each step, the participant's commands where they drove, and
train θ_k+1 on those frames only. (`lfd-study simulate --participants 6` uses all six.)"""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import TEST_PROTOCOLS

from lfd_study.db import unit_of_work
from lfd_study.db.models import Driver, Participant, ParticipantStatus, Trajectory, TrajectoryKind
from lfd_study.study import repository as repo
from lfd_study.study.protocol import ProtocolError, load_protocol, parse_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import simulate_study
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.study.worker import WorkerContext, background_worker, load_demos
from lfd_study.supervisors.intervention import InterventionParams


def test_three_arm_protocol_counts_and_refusals() -> None:
    protocol, _ = load_protocol(TEST_PROTOCOLS / "tiny_three_arm.yaml")
    assert protocol.conditions == ("hc", "rc", "hg")
    assert protocol.demos_per_condition() == {"hc": 4, "rc": 4, "hg": 4}
    # θ_0 and θ_1 of HG before its two iterations, and the evaluated 4
    assert protocol.training_checkpoints()["hg"] == (2, 3, 4)
    plan = protocol.plan(["hg_block", "hc_block", "rc_block"])
    assert plan[1].conditions == ("hc", "rc", "hg")  # the shared demos feed every learner
    assert plan[2].conditions == ("hg",)
    two_arm, _ = load_protocol(Path("study_protocols/pilot.yaml"))
    assert two_arm.conditions == ("hc", "rc")
    text = (TEST_PROTOCOLS / "tiny_three_arm.yaml").read_text()
    with pytest.raises(ProtocolError, match="speed"):
        parse_protocol(text.replace("speed: 0.5", "speed: 2.0"))
    two_arm_text = (TEST_PROTOCOLS / "tiny.yaml").read_text()
    asks_hg = two_arm_text.replace("at_demos: [2, 3]}", "at_demos: [2, 3], conditions: [hc, hg]}")
    with pytest.raises(ProtocolError, match="hg needs an hg_iterations"):
        parse_protocol(asks_hg)


def test_three_arm_simulation_uses_every_order_and_stores_who_drove(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    protocol, source = load_protocol(TEST_PROTOCOLS / "tiny_three_arm.yaml")
    backend = FeatureRidgeBackend()
    ctx = WorkerContext(factory, backend, policy_dir, lease_s=10)
    eager = InterventionParams(threshold=0.2, delay_steps=1, recover_steps=3)
    runtime = SimRuntime(backend, LocalWeights(factory))
    with background_worker(ctx):
        report = simulate_study(
            factory, protocol, source, n_participants=3, runtime=runtime,
            seed=3, timeout_s=300, intervention=eager,
        )  # fmt: skip
    assert report.order_counts == {
        "hc_block → rc_block → hg_block": 1,
        "rc_block → hg_block → hc_block": 1,
        "hg_block → hc_block → rc_block": 1,
    }
    with unit_of_work(factory) as s:
        participants = s.scalars(select(Participant)).all()
        assert {p.status for p in participants} == {ParticipantStatus.COMPLETED}
        human_steps = 0
        for p in participants:
            policies = {(x.condition, x.n_demos) for x in repo.participant_policies(s, p.id)}
            assert {("hg", 2), ("hg", 3), ("hg", 4)} <= policies
            rollouts = s.scalars(
                select(Trajectory)
                .where(
                    Trajectory.participant_id == p.id, Trajectory.kind == TrajectoryKind.HG_ROLLOUT
                )
                .order_by(Trajectory.iteration, Trajectory.id)
            ).all()
            assert [(r.iteration, r.kept) for r in rollouts] == [(0, True), (1, True)]
            for r in rollouts:
                steps = repo.trajectory_steps(s, r.id)
                drivers = [st.driver for st in steps]
                assert drivers[0] == Driver.ROBOT  # the reaction delay: the robot drives first
                human = [st for st in steps if st.driver == Driver.HUMAN]
                human_steps += len(human)
                assert all(st.raw_input is not None for st in human)
                assert all(st.raw_input is None for st in steps if st.driver == Driver.ROBOT)
                demo = load_demos(s, [r.id])[0]
                assert len(demo.states) == len(human)  # HG-DAgger: the human's frames only
                assert demo.controls == [
                    (st.control_rotation, st.control_extension) for st in human
                ]
        assert human_steps > 0
