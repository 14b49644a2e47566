"""The steps table's bulk INSERT, handed to the database driver as plain tuples.

A group commit at forty sessions stores ~240 steps in one transaction. Through SQLAlchemy's
Core executemany, every row's dict of 17 values was re-sorted, checked and run through the
column types' processors one row at a time: in issue 14's profile that cost three times
the database's own work on the rows. Here the columns' processors are looked up once per
dialect (the same ones SQLAlchemy would apply: `TypeEngine.dialect_impl(d).bind_processor(d)`),
applied only to the columns that have one, and the rows go to the driver's executemany
through `Connection.exec_driver_sql`. What is stored is what the Core insert stored, byte for
byte (``tests/study/test_step_rows.py`` compares the two on SQLite and PostgreSQL), except the
raw input: it arrives as its canonical JSON text (what the step's digest hashes), and that
text is what the JSON column gets, not the column type's own ``json.dumps`` of the parsed value
(the same JSON value; docs/data-dictionary.md says so).
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import Dialect, Table
from sqlalchemy.orm import Session

from lfd_study.db.models import Step

#: The columns written, in the INSERT's order (the id is the database's).
COLUMNS = (
    "trajectory_id",
    "t",
    "state",
    "control_rotation",
    "control_extension",
    "raw_input",
    "driver",
    "client_time",
    "server_time",
    "client_frame_t",
    "server_received_at",
    "server_step_ms",
    "server_sent_at",
    "round_trip_ms",
    "frame_displayed_ms",
    "recorded_at",
    "payload_sha256",
)
#: The driver's positional placeholder, per DBAPI paramstyle this module knows.
_PLACEHOLDERS = {"qmark": "?", "format": "%s", "pyformat": "%s"}

Processor = Callable[[Any], Any]
_UNSET = object()


@dataclass(frozen=True)
class InsertPlan:
    """One dialect's INSERT statement and the processors of the columns that have one."""

    sql: str
    #: (column index, processor) for every column whose type converts values.
    processors: tuple[tuple[int, Processor], ...]

    def rows(self, values: Sequence[list[Any]]) -> list[tuple[Any, ...]]:
        """The driver's parameters for `values` (rows of `COLUMNS`, changed in place)."""
        for i, process in self.processors:
            # Rows share values (a group's `recorded_at`, a batch's `server_time` and raw
            # input, the drivers, None): a run of the same object is converted once. Shared
            # by identity only, so a value equal but not identical (1 and 1.0, two equal
            # dicts) is converted on its own; nothing changes a value while rows are built.
            # None goes through the processor too: the JSON column writes it as 'null'.
            last_in: Any = _UNSET
            last_out: Any = None
            for row in values:
                value = row[i]
                if value is not last_in:
                    last_in, last_out = value, process(value)
                row[i] = last_out
        return [tuple(row) for row in values]


_PLANS: dict[tuple[str, str], InsertPlan | None] = {}
#: JSON columns whose values arrive as JSON text (canonical), not as Python values.
JSON_TEXT_COLUMNS = frozenset({"raw_input"})


def _verbatim(text: str) -> str:
    return text


def _json_text_binder(dialect: Dialect, process: Processor | None) -> Processor:
    """What the driver needs for a JSON column given the value's JSON text, or None for the
    value None (which the column's processor writes as JSON ``null``, as it always did)."""
    if process is None:  # no dialect known here leaves JSON unconverted; parse to be safe
        return lambda text: None if text is None else json.loads(text)
    encode = process
    if dialect.name == "sqlite":
        # SQLite's JSON column holds its serialiser's text: JSON text goes in as it is.
        return lambda text: encode(None) if text is None else text
    if dialect.driver == "psycopg":
        from psycopg.types.json import Json

        # PostgreSQL's `json` keeps the text it is given; psycopg's wrapper sends it unchanged.
        return lambda text: encode(None) if text is None else Json(text, dumps=_verbatim)
    return lambda text: encode(None if text is None else json.loads(text))


def insert_plan(dialect: Dialect) -> InsertPlan | None:
    """The plan for `dialect`, or None when its paramstyle is not a positional one known here
    (the caller then inserts through SQLAlchemy Core)."""
    key = (dialect.name, dialect.driver)
    if key not in _PLANS:
        mark = _PLACEHOLDERS.get(dialect.paramstyle)
        if mark is None:
            _PLANS[key] = None
        else:
            table = cast(Table, Step.__table__)
            quote = dialect.identifier_preparer.quote
            names = ", ".join(quote(c) for c in COLUMNS)
            marks = ", ".join([mark] * len(COLUMNS))
            processors = []
            for i, name in enumerate(COLUMNS):
                column_type = table.c[name].type
                process: Processor | None = column_type.dialect_impl(dialect).bind_processor(
                    dialect
                )
                if name in JSON_TEXT_COLUMNS:
                    process = _json_text_binder(dialect, process)
                if process is not None:
                    processors.append((i, process))
            _PLANS[key] = InsertPlan(
                f"INSERT INTO {quote(table.name)} ({names}) VALUES ({marks})",
                tuple(processors),
            )
    return _PLANS[key]


def insert_step_rows(session: Session, values: Sequence[list[Any]]) -> None:
    """INSERT `values` (rows of `COLUMNS`) in the session's transaction, in one executemany."""
    connection = session.connection()
    plan = insert_plan(connection.dialect)
    if plan is None:
        rows = [dict(zip(COLUMNS, row, strict=True)) for row in values]
        for row in rows:
            for name in JSON_TEXT_COLUMNS:
                text = row[name]
                row[name] = None if text is None else json.loads(text)
        session.execute(cast(Table, Step.__table__).insert(), rows)
        return
    connection.exec_driver_sql(plan.sql, plan.rows(values))


def row_values(
    trajectory_id: int,
    t: int,
    state: str,
    control: tuple[float, float],
    raw_input: str | None,
    driver: Any,
    client_time: float | None,
    server_time: dt.datetime,
    timing: Any,
    recorded_at: dt.datetime,
    digest: str,
) -> list[Any]:
    """One row of `COLUMNS` (`timing` is a `steps.StepTiming`)."""
    return [
        trajectory_id,
        t,
        state,
        control[0],
        control[1],
        raw_input,
        driver,
        client_time,
        server_time,
        timing.client_frame_t,
        timing.server_received_at,
        timing.server_step_ms,
        timing.server_sent_at,
        timing.round_trip_ms,
        timing.frame_displayed_ms,
        recorded_at,
        digest,
    ]
