"""A demonstration's own clock in the exports: the time it stood paused (a reload, a
take-over, the experimenter's pause) is stored in `teleop_pauses` and taken out of it."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import pandas as pd
import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import protocol_path

from lfd_study.analysis.export import export_study
from lfd_study.analysis.export_parquet import read_parquet_frame
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import TeleopPause, Trajectory
from lfd_study.sim.state import SceneState
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.protocol import load_protocol
from lfd_study.study.teleop import finish_trajectory, start_trajectory

T0 = dt.datetime(2026, 12, 15, 9, 0, 0, tzinfo=dt.UTC)


def _demo(factory: sessionmaker[Session], pid: int, pauses: list[float], finish: bool) -> int:
    with unit_of_work(factory) as s:
        info = start_trajectory(s, pid, 1)
    state = SceneState.from_json(info.initial_state)
    with unit_of_work(factory) as s:
        record_steps(
            s,
            info.trajectory_id,
            [StepIn(t=t, state=state.to_json(), control=(0.1, 0.2)) for t in range(3)],
        )
        for k, seconds in enumerate(pauses):
            at = T0 + dt.timedelta(seconds=10 * (k + 1))
            s.add(
                TeleopPause(
                    trajectory_id=info.trajectory_id,
                    t=k + 1,
                    paused_at=at,
                    resumed_at=at + dt.timedelta(seconds=seconds),
                    seconds=seconds,
                )
            )
        if finish:
            finish_trajectory(s, info.trajectory_id, success=False)
    with unit_of_work(factory) as s:
        traj = s.get_one(Trajectory, info.trajectory_id)
        traj.started_at = T0
        if finish:
            traj.finished_at = T0 + dt.timedelta(seconds=100)
    return info.trajectory_id


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_active_seconds_leave_out_the_pauses(
    factory: sessionmaker[Session], tmp_path: Path, fmt: str
) -> None:
    protocol, source = load_protocol(protocol_path("two_demos.yaml"))
    with unit_of_work(factory) as s:
        study = create_study(s, protocol, source)
        s.flush()
        study_id = study.id
        pids = [e.participant_id for e in enrol(s, study.id, 2)]
    for pid in pids:
        with unit_of_work(factory) as s:
            give_consent(s, pid, 0, "t2")
    paused = _demo(factory, pids[0], [12.5, 7.5], finish=True)
    plain = _demo(factory, pids[1], [], finish=True)
    export_study(factory, study_id, tmp_path, fmt=fmt, sqlite_copy=False)  # type: ignore[arg-type]
    if fmt == "csv":
        with (tmp_path / "trajectories.csv").open(newline="") as f:
            rows = {int(r["id"]): r for r in csv.DictReader(f)}
        header = list(rows[paused])
        got = {i: (float(r["paused_seconds"]), float(r["active_seconds"])) for i, r in rows.items()}
    else:
        frame: pd.DataFrame = read_parquet_frame(tmp_path / "trajectories.parquet")
        header = list(frame.columns)
        got = {
            int(r.id): (float(r.paused_seconds), float(r.active_seconds))
            for r in frame.itertuples()
        }
    assert got == {paused: (20.0, 80.0), plain: (0.0, 100.0)}
    at = header.index("finished_at")
    assert header[at + 1 : at + 3] == ["paused_seconds", "active_seconds"]
