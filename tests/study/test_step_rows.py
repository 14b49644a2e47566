"""The steps table's driver-level INSERT (`study.kernel.step_rows`) stores what SQLAlchemy
Core's insert stored, value for value and byte for byte, on SQLite and PostgreSQL: the same
steps go through both into two trajectories and every column is read back as the database
holds it (SQLite: its storage class and value; PostgreSQL: the column's text).

One column differs on purpose: the raw input arrives as its canonical JSON text (what the
digest hashes) and is stored as that text, where the Core insert stored the JSON type's
``json.dumps`` of the parsed value; the two hold the same JSON value."""

from __future__ import annotations

import datetime as dt
import json
from typing import Any, cast

from sqlalchemy import Table, insert, text
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import Step
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.world import SingulationWorld
from lfd_study.study.kernel import steps as steps_module
from lfd_study.study.kernel.step_rows import COLUMNS, _json_text_binder, insert_step_rows
from lfd_study.study.kernel.steps import StepIn, StepTiming, clean_steps
from lfd_study.study.teleop import start_trajectory


def _steps() -> list[StepIn]:
    """Every kind of value a step row holds: human steps with raw input and timings (some
    None), robot steps with none, signed zeros and the control bounds, a client clock."""
    world = SingulationWorld(WorldConfig())
    world.reset_to(held_out_states(WorldConfig())[0])
    at = dt.datetime(2026, 12, 15, 7, 30, 0, 123456, tzinfo=dt.UTC)
    out = []
    for t in range(12):
        state = world.state()
        world.step((0.5, 1.0))
        human = t % 3 != 2
        timing = (
            StepTiming(
                client_frame_t=t,
                server_received_at=at + dt.timedelta(milliseconds=t),
                server_step_ms=0.25 * t,
                server_sent_at=at + dt.timedelta(milliseconds=t, microseconds=7),
                round_trip_ms=None if t == 4 else 30.5 + t,
                frame_displayed_ms=1000.0 + t,
            )
            if human
            else None
        )
        out.append(
            StepIn(
                t=t,
                state=state if t % 2 else state.to_json(),
                control=[(-0.0, 1.0), (1.0, -1.0), (0.1, 0.2)][t % 3],
                driver="human" if human else "robot",
                raw_input={"device": "gamepad", "mapping": {"é": [1, 2.5]}, "values": [t, 0.5]}
                if human
                else None,
                client_time=None if t == 1 else 1234.5 + t,
                server_time=None if t == 5 else at + dt.timedelta(seconds=t),
                timing=timing,
            )
        )
    return out


def _stored(s: Session, trajectory_id: int) -> list[tuple[Any, ...]]:
    """The rows in t order (``steps.t``: PostgreSQL would order ``t`` by the text column)."""
    columns = [c for c in COLUMNS if c != "trajectory_id"]
    if s.get_bind().dialect.name == "sqlite":
        select_list = ", ".join(f"typeof({c}), {c}" for c in columns)
    else:
        select_list = ", ".join(f"{c}::text" for c in columns)
    rows = s.execute(
        text(f"SELECT {select_list} FROM steps WHERE trajectory_id = :tid ORDER BY steps.t"),
        {"tid": trajectory_id},
    ).all()
    return [tuple(r) for r in rows]


def test_driver_insert_stores_what_the_core_insert_stored(factory: sessionmaker[Session]) -> None:
    _, enrolments = make_study(factory, 2, "tiny.yaml")
    trajectories = []
    for enrolment in enrolments:
        participant = synthetic(enrolment)
        task = walk_to(factory, participant, "hc_demos", "tiny.yaml")
        with unit_of_work(factory) as s:
            info = start_trajectory(s, participant.participant_id, task.phase_index)
        trajectories.append(info.trajectory_id)
    cleaned = clean_steps(_steps())
    now = dt.datetime(2026, 12, 15, 8, 0, tzinfo=dt.UTC)
    core, driver = trajectories
    with unit_of_work(factory) as s:
        rows = [
            dict(zip(COLUMNS, row, strict=True)) for row in steps_module._rows(core, cleaned, now)
        ]
        for row in rows:  # the Core insert gets the value, as before step_rows took text
            row["raw_input"] = None if row["raw_input"] is None else json.loads(row["raw_input"])
        s.execute(insert(cast(Table, Step.__table__)), rows)
        insert_step_rows(s, steps_module._rows(driver, cleaned, now))
    with unit_of_work(factory) as s:
        by_core, by_driver = _stored(s, core), _stored(s, driver)
    assert len(by_core) == len(cleaned) == 12
    raw_at = COLUMNS.index("raw_input") - 1  # trajectory_id is not read back
    if factory.kw["bind"].dialect.name == "sqlite":
        raw_at = 2 * raw_at + 1  # (typeof, value) pairs
    for c, core_row, driver_row in zip(cleaned, by_core, by_driver, strict=True):
        assert driver_row[:raw_at] + driver_row[raw_at + 1 :] == (
            core_row[:raw_at] + core_row[raw_at + 1 :]
        )
        assert driver_row[raw_at] == ("null" if c.raw_input is None else c.raw_input)
        assert json.loads(driver_row[raw_at]) == json.loads(core_row[raw_at])
    # What the comparison covers: a robot step's raw input is JSON 'null' (not SQL NULL),
    # as the Core insert wrote it, and timestamps carry their microseconds.
    flat = [str(v) for row in by_core for v in row]
    assert "null" in flat
    assert any(".123456" in v for v in flat)


def test_raw_input_text_reaches_an_unknown_dialect_as_its_value() -> None:
    """A dialect this module has no shortcut for gets the parsed value through the column's
    own processor, so its JSON is encoded as the Core insert would encode it."""

    class Other:
        name, driver = "otherdb", "otherdriver"

    def encode(value: object) -> str:
        return "encoded:" + json.dumps(value)

    bind = _json_text_binder(cast(Any, Other()), encode)
    assert bind('{"a":[1,2.5]}') == encode({"a": [1, 2.5]})
    assert bind(None) == encode(None)
    assert _json_text_binder(cast(Any, Other()), None)('{"a":1}') == {"a": 1}
