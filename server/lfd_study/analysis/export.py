"""Export one study for analysts: one CSV per table, a data dictionary, a SQLite copy.

- Long format, one row per database row; participants appear by their pseudonymous code
  (``participant_code`` is added wherever a row belongs to a participant). Link-token and
  session-key hashes, browser client info and experimenter accounts are never exported.
- Text cells beginning with ``= + - @``, a tab or a carriage return are prefixed with
  ``'`` so a spreadsheet shows them instead of evaluating them; numbers are written as
  numbers, untouched (a negative control stays ``-0.5``).
- Every file is written to a temporary name, fsynced and renamed: a crash never leaves a
  half-written export that looks complete.
- The SQLite copy is made with SQLite's backup API from a SQLite store (then scrubbed down
  to this study), or built from the same rows when the store is PostgreSQL.
"""

from __future__ import annotations

import csv
import datetime as dt
import enum
import json
import sqlite3
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Select, create_engine, select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.analysis.atomic import atomic_open, atomic_path
from lfd_study.db.models import (
    AuditEvent,
    Base,
    ConsentRecord,
    Evaluation,
    Job,
    Label,
    OrderAssignment,
    Participant,
    ParticipantSession,
    PhaseProgress,
    Policy,
    QuestionnaireAnswer,
    Step,
    Study,
    Trajectory,
)
from lfd_study.study.errors import NotFound

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def guard_cell(value: Any) -> Any:
    """A CSV cell safe to open in a spreadsheet; non-text values are returned unchanged."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, int | float):
        return value
    if isinstance(value, dt.datetime):
        return value.isoformat()
    if isinstance(value, dict | list):
        value = json.dumps(value, sort_keys=True, separators=(",", ":"))
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    text = str(value)
    if text.startswith(FORMULA_PREFIXES):
        return "'" + text
    return text


@dataclass(frozen=True)
class TableExport:
    name: str
    model: Any
    columns: Sequence[str]
    query: Callable[[int], Select[Any]]
    description: str


def _participant_ids(study_id: int) -> Any:
    return select(Participant.id).where(Participant.study_id == study_id)


def _trajectory_ids(study_id: int) -> Any:
    return select(Trajectory.id).where(Trajectory.participant_id.in_(_participant_ids(study_id)))


def _cols(model: Any, exclude: Iterable[str] = ()) -> list[str]:
    skip = set(exclude)
    return [c.name for c in model.__table__.columns if c.name not in skip]


def _by_participant(model: Any) -> Callable[[int], Select[Any]]:
    def query(study_id: int) -> Select[Any]:
        return (
            select(model, Participant.code)
            .join(Participant, Participant.id == model.participant_id)
            .where(Participant.study_id == study_id)
            .order_by(model.id)
        )

    return query


def _by_trajectory(model: Any) -> Callable[[int], Select[Any]]:
    def query(study_id: int) -> Select[Any]:
        return (
            select(model, Participant.code)
            .join(Trajectory, Trajectory.id == model.trajectory_id)
            .join(Participant, Participant.id == Trajectory.participant_id)
            .where(Participant.study_id == study_id)
            .order_by(model.id)
        )

    return query


def _evaluations(study_id: int) -> Any:
    return (
        select(Evaluation, Participant.code)
        .join(Policy, Policy.id == Evaluation.policy_id)
        .join(Participant, Participant.id == Policy.participant_id)
        .where(Participant.study_id == study_id)
        .order_by(Evaluation.id)
    )


def _studies(study_id: int) -> Select[Any]:
    return select(Study).where(Study.id == study_id)


def _participants(study_id: int) -> Select[Any]:
    return select(Participant).where(Participant.study_id == study_id).order_by(Participant.id)


def _jobs(study_id: int) -> Any:
    return (
        select(Job, Participant.code)
        .join(Participant, Participant.id == Job.participant_id)
        .where(Participant.study_id == study_id)
        .order_by(Job.id)
    )


def _audit(study_id: int) -> Select[Any]:
    return select(AuditEvent).where(AuditEvent.study_id == study_id).order_by(AuditEvent.id)


TABLES: list[TableExport] = [
    TableExport(
        "studies",
        Study,
        _cols(Study),
        _studies,
        "The study and the protocol as run (frozen snapshot, SHA-256, source text).",
    ),
    TableExport(
        "participants",
        Participant,
        _cols(Participant, ["token_sha256"]),
        _participants,
        "Participants by pseudonymous code; progress and status.",
    ),
    TableExport(
        "order_assignments",
        OrderAssignment,
        _cols(OrderAssignment),
        _by_participant(OrderAssignment),
        "Counterbalanced block orders; append-only, the highest seq is current.",
    ),
    TableExport(
        "phase_progress",
        PhaseProgress,
        _cols(PhaseProgress),
        _by_participant(PhaseProgress),
        "When each participant entered and left each phase.",
    ),
    TableExport(
        "consent_records",
        ConsentRecord,
        _cols(ConsentRecord),
        _by_participant(ConsentRecord),
        "Consent given: version and hash of the text.",
    ),
    TableExport(
        "participant_sessions",
        ParticipantSession,
        _cols(ParticipantSession, ["session_key_sha256", "client_info"]),
        _by_participant(ParticipantSession),
        "Browser sessions (no client details).",
    ),
    TableExport(
        "trajectories",
        Trajectory,
        _cols(Trajectory),
        _by_participant(Trajectory),
        "Every trajectory: kind, slot/attempt, kept or discarded and why, success.",
    ),
    TableExport(
        "steps",
        Step,
        _cols(Step),
        _by_trajectory(Step),
        "Every step: scene state before the control, control executed, raw input, "
        "who drove it, server timestamps.",
    ),
    TableExport(
        "labels",
        Label,
        _cols(Label),
        _by_trajectory(Label),
        "Retroactive labels; every revision (edits append; the highest is current).",
    ),
    TableExport(
        "questionnaire_answers",
        QuestionnaireAnswer,
        _cols(QuestionnaireAnswer),
        _by_participant(QuestionnaireAnswer),
        "Questionnaire answers, one row per item.",
    ),
    TableExport(
        "policies",
        Policy,
        _cols(Policy, ["weights_blob"]),
        _by_participant(Policy),
        "Trained policies: condition, iteration, demos, dataset, weights file, metrics.",
    ),
    TableExport(
        "evaluations",
        Evaluation,
        _cols(Evaluation),
        _evaluations,
        "Each policy on each held-out initial state: success and steps.",
    ),
    TableExport("jobs", Job, _cols(Job), _jobs, "Training and evaluation jobs."),
    TableExport(
        "audit_events",
        AuditEvent,
        _cols(AuditEvent),
        _audit,
        "The append-only audit log of this study.",
    ),
]

COLUMN_NOTES = {
    "participant_code": "pseudonymous participant code (added by the export)",
    "control_rotation": "executed control, normalised [-1, 1] (×1.5° per step by default)",
    "control_extension": "executed control, normalised [-1, 1] (×1 cm per step by default)",
    "rotation": "label: normalised rotation correction in [-1, 1]",
    "extension": "label: normalised extension correction in [-1, 1]",
    "revision": "label revision; 1 is the first label, each edit adds one (edit count = max-1)",
    "state": "scene state before the control (SceneState JSON, cm and rad)",
    "driver": "who chose the executed control: human or robot",
    "kept": "1 when the trajectory fills its slot (counts as data); 0 when discarded",
    "discard_reason": "why a trajectory is not kept: redone, interrupted, abandoned, withdrawn",
    "conditions": "learning conditions whose datasets this trajectory feeds (hc, rc)",
    "slot": "which demonstration of the phase (0-based); attempt counts retries of a slot",
    "n_demos": "number of demonstrations the policy was trained on",
    "iteration": "index of the policy among its condition's training points (RC: θ_k)",
    "success": "1 when some object ended ≥ 10 cm from all others",
    "payload_sha256": "hash of the stored payload, used to answer resends idempotently",
    "phase_index": "position in the participant's flattened phase sequence",
}


def _rows(session: Session, table: TableExport, study_id: int) -> Iterator[dict[str, Any]]:
    result = session.execute(table.query(study_id).execution_options(yield_per=2000))
    for row in result:
        obj = row[0]
        record = {c: getattr(obj, c) for c in table.columns}
        if len(row) > 1:
            record["participant_code"] = row[1]
        elif isinstance(obj, Participant):
            record["participant_code"] = obj.code
        yield record


def _header(table: TableExport) -> list[str]:
    extra = [] if table.name in ("studies", "audit_events") else ["participant_code"]
    return [*extra, *table.columns]


def results_rows(session: Session, study_id: int) -> list[dict[str, Any]]:
    """Success per participant, condition and number of demos (from the evaluations)."""
    rows = session.execute(
        select(Participant.code, Policy.id, Policy.condition, Policy.n_demos, Evaluation.success)
        .join(Policy, Policy.participant_id == Participant.id)
        .join(Evaluation, Evaluation.policy_id == Policy.id)
        .where(Participant.study_id == study_id)
    ).all()
    grouped: dict[tuple[str, int, str, int], list[int]] = {}
    for code, pid, condition, n, success in rows:
        grouped.setdefault((code, pid, condition, n), []).append(int(success))
    return [
        {
            "participant_code": code,
            "policy_id": pid,
            "condition": condition,
            "n_demos": n,
            "successes": sum(v),
            "n_states": len(v),
            "success_rate": sum(v) / len(v),
        }
        for (code, pid, condition, n), v in sorted(
            grouped.items(), key=lambda k: (k[0][0], k[0][2], k[0][3])
        )
    ]


def export_study(factory: sessionmaker[Session], study_id: int, out_dir: Path) -> list[Path]:
    """Write the export of `study_id` into `out_dir`; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with factory() as session:
        if session.get(Study, study_id) is None:
            raise NotFound(f"study {study_id} does not exist")
        dictionary: list[dict[str, Any]] = []
        for table in TABLES:
            header = _header(table)
            path = out_dir / f"{table.name}.csv"

            def write(fh: Any, table: TableExport = table, header: list[str] = header) -> None:
                writer = csv.DictWriter(fh, fieldnames=header)
                writer.writeheader()
                for record in _rows(session, table, study_id):
                    writer.writerow({k: guard_cell(record.get(k)) for k in header})

            with atomic_open(path) as fh:
                write(fh)
            written.append(path)
            columns = {c.name: c for c in table.model.__table__.columns}
            for name in header:
                col = columns.get(name)
                dictionary.append(
                    {
                        "table": table.name,
                        "column": name,
                        "type": str(col.type) if col is not None else "TEXT",
                        "description": COLUMN_NOTES.get(
                            name, table.description if name == "id" else ""
                        ),
                    }
                )
        results = results_rows(session, study_id)
        res_header = [
            "participant_code",
            "policy_id",
            "condition",
            "n_demos",
            "successes",
            "n_states",
            "success_rate",
        ]

        def write_results(fh: Any) -> None:
            writer = csv.DictWriter(fh, fieldnames=res_header)
            writer.writeheader()
            for r in results:
                writer.writerow({k: guard_cell(r[k]) for k in res_header})

        path = out_dir / "results.csv"
        with atomic_open(path) as fh:
            write_results(fh)
        written.append(path)
        for name in res_header:
            dictionary.append(
                {
                    "table": "results",
                    "column": name,
                    "type": "derived",
                    "description": "success on the held-out states per policy "
                    "(derived from evaluations)"
                    if name == "success_rate"
                    else COLUMN_NOTES.get(name, ""),
                }
            )
        bind_url = session.get_bind().engine.url
    tables_doc = {t.name: t.description for t in TABLES}

    def write_dictionary(fh: Any) -> None:
        writer = csv.DictWriter(fh, fieldnames=["table", "column", "type", "description"])
        writer.writeheader()
        for entry in dictionary:
            if entry["column"] == "id" and not entry["description"]:
                entry["description"] = tables_doc.get(entry["table"], "")
            writer.writerow({k: guard_cell(v) for k, v in entry.items()})

    path = out_dir / "data_dictionary.csv"
    with atomic_open(path) as fh:
        write_dictionary(fh)
    written.append(path)
    copy = out_dir / "study.sqlite3"
    if bind_url.get_backend_name() == "sqlite" and bind_url.database:
        _sqlite_backup_copy(Path(bind_url.database), study_id, copy)
    else:
        _sqlite_rebuilt_copy(factory, study_id, copy)
    written.append(copy)
    return written


KNOWN = {t.name for t in TABLES} | {"alembic_version"}


def _scrub(conn: sqlite3.Connection, study_id: int) -> None:
    """Reduce a full copy to one study and remove secrets (hashes, client info, accounts)."""
    s = int(study_id)
    conn.execute("PRAGMA foreign_keys = OFF")
    for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'").fetchall():
        conn.execute(f'DROP TRIGGER "{name}"')
    for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall():
        if name not in KNOWN and not name.startswith("sqlite_"):
            conn.execute(f'DROP TABLE "{name}"')
    people = f"(SELECT id FROM participants WHERE study_id = {s})"
    statements = [
        f"DELETE FROM studies WHERE id != {s}",
        f"DELETE FROM participants WHERE study_id != {s}",
        *[
            f"DELETE FROM {t} WHERE participant_id NOT IN {people}"
            for t in (
                "order_assignments",
                "phase_progress",
                "consent_records",
                "participant_sessions",
                "trajectories",
                "questionnaire_answers",
                "policies",
            )
        ],
        "DELETE FROM steps WHERE trajectory_id NOT IN (SELECT id FROM trajectories)",
        "DELETE FROM labels WHERE trajectory_id NOT IN (SELECT id FROM trajectories)",
        "DELETE FROM evaluations WHERE policy_id NOT IN (SELECT id FROM policies)",
        f"DELETE FROM jobs WHERE participant_id IS NULL OR participant_id NOT IN {people}",
        f"DELETE FROM audit_events WHERE study_id IS NULL OR study_id != {s}",
        "UPDATE participants SET token_sha256 = 'redacted-' || id",
        "UPDATE participant_sessions SET session_key_sha256 = 'redacted-' || id, "
        "client_info = '{}'",
    ]
    for statement in statements:
        conn.execute(statement)
    conn.commit()
    conn.execute("VACUUM")


def _sqlite_backup_copy(source: Path, study_id: int, dest: Path) -> None:
    with atomic_path(dest) as tmp:
        src = sqlite3.connect(source)
        dst = sqlite3.connect(tmp)
        try:
            src.backup(dst)
            dst.execute("PRAGMA journal_mode = DELETE")
            _scrub(dst, study_id)
        finally:
            dst.close()
            src.close()


def _sqlite_rebuilt_copy(factory: sessionmaker[Session], study_id: int, dest: Path) -> None:
    with atomic_path(dest) as tmp:
        target = create_engine(f"sqlite:///{tmp}")
        tables = [t.model.__table__ for t in TABLES]
        Base.metadata.create_all(target, tables=tables)
        with factory() as session, target.begin() as conn:
            for table in TABLES:
                columns = [c.name for c in table.model.__table__.columns]
                batch: list[dict[str, Any]] = []
                for row in session.execute(table.query(study_id).execution_options(yield_per=2000)):
                    obj = row[0]
                    batch.append({c: getattr(obj, c) for c in columns})
                    if len(batch) >= 2000:
                        conn.execute(table.model.__table__.insert(), batch)
                        batch = []
                if batch:
                    conn.execute(table.model.__table__.insert(), batch)
            conn.exec_driver_sql("UPDATE participants SET token_sha256 = 'redacted-' || id")
            conn.exec_driver_sql(
                "UPDATE participant_sessions SET session_key_sha256 = 'redacted-' || id, "
                "client_info = '{}'"
            )
        target.dispose()
