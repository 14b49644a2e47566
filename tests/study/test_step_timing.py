"""Latency is stored with each human step and label and exported with its units: timing is
not part of a step's payload (a resend with other timings is the same step) and bad
timings are refused."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.analysis.export import export_study
from lfd_study.db import unit_of_work
from lfd_study.db.models import Step
from lfd_study.study.errors import InvalidInput
from lfd_study.study.kernel.steps import StepIn, StepTiming, record_steps
from lfd_study.study.teleop import start_trajectory


def _step(state: str, timing: StepTiming) -> StepIn:
    return StepIn(t=0, state=state, control=(0.1, 0.2), timing=timing)


def test_timing_is_stored_exported_and_checked(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    study_id, enrolments = make_study(factory, 1, "tiny.yaml")
    participant = synthetic(enrolments[0])
    task = walk_to(factory, participant, "hc_demos", "tiny.yaml")
    received = dt.datetime(2026, 12, 15, 2, 0, tzinfo=dt.UTC)
    timing = StepTiming(
        client_frame_t=0,
        server_received_at=received,
        server_step_ms=1.5,
        server_sent_at=received + dt.timedelta(milliseconds=2),
        round_trip_ms=42.0,
        frame_displayed_ms=1234.5,
    )
    with unit_of_work(factory) as s:
        info = start_trajectory(s, participant.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [_step(info.initial_state, timing)])
    with unit_of_work(factory) as s:  # a resend with other timings: the same step
        again = _step(info.initial_state, StepTiming(round_trip_ms=99.0))
        ack = record_steps(s, info.trajectory_id, [again])
        assert ack.duplicates == 1
        stored = s.scalars(select(Step).where(Step.trajectory_id == info.trajectory_id)).one()
        assert stored.round_trip_ms == 42.0
        assert stored.client_frame_t == 0
        assert stored.server_received_at == received
    with pytest.raises(InvalidInput, match="round_trip_ms"):
        StepTiming(round_trip_ms=float("nan"))
    with pytest.raises(InvalidInput, match="client_frame_t"):
        StepTiming(client_frame_t=True)
    export_study(factory, study_id, tmp_path, sqlite_copy=False)
    with (tmp_path / "steps.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[0]["round_trip_ms"]) == 42.0
    assert float(rows[0]["server_step_ms"]) == 1.5
    assert float(rows[0]["frame_displayed_ms"]) == 1234.5
    with (tmp_path / "data_dictionary.csv").open(newline="", encoding="utf-8") as fh:
        described = {(r["table"], r["column"]): r for r in csv.DictReader(fh)}
    assert described["steps", "round_trip_ms"]["unit"].startswith("ms")
    assert described["labels", "frame_delay_ms"]["unit"] == "ms"
