"""Intervention (HG) rollouts in the LeRobot dataset: the human-driven frames are the
supervision (`label_mask`), the action is what was executed."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS

from lfd_study.analysis.export_lerobot import export_lerobot
from lfd_study.db import models as m
from lfd_study.db import unit_of_work
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_state
from lfd_study.sim.rollout import replay
from lfd_study.study import enrolment
from lfd_study.study.protocol import load_protocol
from lfd_study.study.sim_setup import world_config


def test_an_hg_rollout_is_an_episode_supervised_where_the_human_drove(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    config = world_config(protocol.settings)
    start = training_state(WorldConfig(), 0, 0)
    controls = np.array([[0.2, 0.8]] * 6 + [[-0.5, 0.3]] * 4)
    run = replay(config, start, controls)
    human = [False] * 6 + [True] * 4  # the robot drove, then the participant took over
    with unit_of_work(factory) as s:
        study = enrolment.create_study(s, protocol, source)
        enrolment.enrol(s, study.id, 1)
        participant = s.query(m.Participant).filter_by(study_id=study.id).one()
        traj = m.Trajectory(
            participant_id=participant.id, phase_index=0, phase_id="hg.intervene",
            kind=m.TrajectoryKind.HG_ROLLOUT, conditions=["hg"], iteration=1, slot=0,
            initial_state=start.to_json(), initial_state_seed=0,
            status=m.TrajectoryStatus.COMPLETE, kept=True, accepted=True, success=False,
        )  # fmt: skip
        s.add(traj)
        s.flush()
        for t, (control, by_human) in enumerate(zip(controls, human, strict=True)):
            s.add(
                m.Step(
                    trajectory_id=traj.id, t=t, state=run.states[t].to_json(),
                    control_rotation=float(control[0]), control_extension=float(control[1]),
                    driver=m.Driver.HUMAN if by_human else m.Driver.ROBOT,
                    payload_sha256=hashlib.sha256(f"{t}".encode()).hexdigest(),
                )
            )  # fmt: skip
        study_id = study.id
    out = tmp_path / "lerobot"
    export_lerobot(factory, study_id, out, condition="hg")
    frames = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pylist()
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["kind"] for e in episodes] == ["hg_rollout"]
    assert [f["label_mask"] for f in frames] == human
    assert [f["driver_human"] for f in frames] == human
    np.testing.assert_array_equal([f["action"] for f in frames], np.float32(controls))
