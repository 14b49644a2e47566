"""Export one study for analysts: one CSV (or typed Parquet) file per table, a data
dictionary, a Frictionless ``datapackage.json`` and a SQLite copy.

- Long format, one row per database row; participants appear by their pseudonymous code
  (``participant_code`` on every row that belongs to a participant, and only there: the
  participants table does not repeat it as ``code``). Which stored columns are exported is
  the data dictionary's decision (``data_dictionary.yaml``): link-token and session-key
  hashes, browser client info, weights blobs and experimenter accounts never are, and a
  column the dictionary does not know is withheld until someone documents it.
- ``steps.state`` stays the exact SceneState JSON (replays need it) and is also flattened
  into typed columns (joints, gripper, object poses) so no analyst has to parse JSON.
- CSV: text cells beginning with ``= + - @``, a tab or a carriage return are prefixed with
  ``'`` so a spreadsheet shows them instead of evaluating them; numbers are written as
  numbers (integers without ``.0``, a negative control stays ``-0.5``), booleans as 1/0,
  timestamps ISO 8601 with ``+00:00``. The dictionary names each column's pandas dtype.
- Every file is written to a temporary name, fsynced and renamed: a crash never leaves a
  half-written export that looks complete.
- Everything is read from one snapshot (``export_snapshot``), never under the store's
  write lock: an export does not stall a running study.
"""

from __future__ import annotations

import csv
import datetime as dt
import enum
import json
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session, sessionmaker

import lfd_study
from lfd_study.analysis.atomic import atomic_open
from lfd_study.analysis.data_dictionary import (
    DICTIONARY_HEADER,
    ColumnDoc,
    dictionary_rows,
    document,
    exported_columns,
    frictionless_field,
    table_description,
)
from lfd_study.analysis.export_snapshot import PacedFile, store_snapshot, write_sqlite_copy
from lfd_study.db.models import (
    AuditEvent,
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
    TeleopPause,
    Trajectory,
    utcnow,
)
from lfd_study.db.remote_models import CheckResult, InteractionEvent
from lfd_study.sim.state_vector import state_feature_names
from lfd_study.study.errors import InvalidInput, NotFound
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.sim_setup import world_config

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
    """One exported table: its model and the query selecting one study's rows (with the
    owner's participant code as a second column where a row belongs to a participant)."""

    name: str
    model: Any
    query: Callable[[int], Select[Any]]
    #: Exported only when asked for (`export_study(..., opt_in=...)`): the interaction log
    #: is behaviour beside the task, not what the study set out to measure.
    opt_in: bool = False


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
    TableExport("studies", Study, _studies),
    TableExport("participants", Participant, _participants),
    TableExport("order_assignments", OrderAssignment, _by_participant(OrderAssignment)),
    TableExport("phase_progress", PhaseProgress, _by_participant(PhaseProgress)),
    TableExport("consent_records", ConsentRecord, _by_participant(ConsentRecord)),
    TableExport("participant_sessions", ParticipantSession, _by_participant(ParticipantSession)),
    TableExport("trajectories", Trajectory, _by_participant(Trajectory)),
    TableExport("steps", Step, _by_trajectory(Step)),
    TableExport("labels", Label, _by_trajectory(Label)),
    TableExport("teleop_pauses", TeleopPause, _by_trajectory(TeleopPause)),
    TableExport("questionnaire_answers", QuestionnaireAnswer, _by_participant(QuestionnaireAnswer)),
    TableExport("check_results", CheckResult, _by_participant(CheckResult)),
    TableExport(
        "interaction_events", InteractionEvent, _by_participant(InteractionEvent), opt_in=True
    ),
    TableExport("policies", Policy, _by_participant(Policy)),
    TableExport("evaluations", Evaluation, _evaluations),
    TableExport("jobs", Job, _jobs),
    TableExport("audit_events", AuditEvent, _audit),
]
OPT_IN_TABLES = tuple(t.name for t in TABLES if t.opt_in)
WITHOUT_CODE = ("studies", "audit_events")
RESULTS_COLUMNS = (
    "participant_code", "policy_id", "condition", "n_demos", "successes", "n_states",
    "success_rate",
)  # fmt: skip


def state_columns(n_objects: int) -> list[str]:
    """The typed columns `steps.state` is flattened into: the state's step, then the
    simulator's state vector (`sim.state_vector`, the env's and LeRobot's order)."""
    return ["state_step", *state_feature_names(n_objects)]


def flat_state(state_json: str) -> dict[str, Any]:
    """`state_columns`' values of one stored state (exact floats, not the float32 vector)."""
    data = json.loads(state_json)
    robot = data["robot"]
    values = [robot["rotation"], robot["extension"], *robot["gripper_position"]]
    for obj in data["objects"]:
        values += [*obj["position"], obj["angle"]]
    names = state_feature_names(len(data["objects"]))
    return {"state_step": int(data["step"]), **dict(zip(names, map(float, values), strict=True))}


#: Derived columns of `trajectories`, right after `finished_at`: how long the trajectory
#: stood paused (reloads, reconnects, take-overs, the experimenter's pause) and its own
#: clock without those stand-stills, which is the time a participant spent on it.
TRAJECTORY_CLOCK_COLUMNS = ("paused_seconds", "active_seconds")


def table_columns(table: TableExport, n_objects: int) -> list[str]:
    """The header of one flat table: the owner's code, the documented stored columns, for
    steps the flattened state right after `state`, for trajectories their clock."""
    columns = exported_columns(table.name, table.model)
    if table.name == "steps":
        at = columns.index("state") + 1
        columns = [*columns[:at], *state_columns(n_objects), *columns[at:]]
    if table.name == "trajectories":
        at = columns.index("finished_at") + 1
        columns = [*columns[:at], *TRAJECTORY_CLOCK_COLUMNS, *columns[at:]]
    extra = [] if table.name in WITHOUT_CODE else ["participant_code"]
    return [*extra, *columns]


def table_rows(session: Session, table: TableExport, study_id: int) -> Iterator[dict[str, Any]]:
    """One study's rows of `table`, streamed, as typed Python values keyed by column."""
    columns = [c.name for c in table.model.__table__.columns]
    paused = _paused_seconds(session, study_id) if table.name == "trajectories" else {}
    result = session.execute(table.query(study_id).execution_options(yield_per=2000))
    for row in result:
        values = cast("Sequence[Any]", row)  # the entity, then the participant's code if joined
        obj = values[0]
        record = {c: getattr(obj, c) for c in columns}
        if len(values) > 1:
            record["participant_code"] = values[1]
        elif isinstance(obj, Participant):
            record["participant_code"] = obj.code
        if table.name == "steps":
            record.update(flat_state(record["state"]))
        if table.name == "trajectories":
            record.update(trajectory_clock(obj, paused.get(obj.id, 0.0)))
        yield record


def _paused_seconds(session: Session, study_id: int) -> dict[int, float]:
    rows = session.execute(
        select(TeleopPause.trajectory_id, func.sum(TeleopPause.seconds))
        .where(TeleopPause.trajectory_id.in_(_trajectory_ids(study_id)))
        .group_by(TeleopPause.trajectory_id)
    )
    return {trajectory_id: float(total) for trajectory_id, total in rows}


def trajectory_clock(trajectory: Trajectory, paused_s: float) -> dict[str, float | None]:
    """`TRAJECTORY_CLOCK_COLUMNS` of one trajectory; no active time while it is recording."""
    if trajectory.finished_at is None:
        return {"paused_seconds": paused_s, "active_seconds": None}
    wall = (trajectory.finished_at - trajectory.started_at).total_seconds()
    return {"paused_seconds": paused_s, "active_seconds": max(0.0, wall - paused_s)}


def model_rows(session: Session, name: str, study_id: int) -> Iterator[Any]:
    """One study's model instances of table `name` (for rebuilding the SQLite copy)."""
    table = next(t for t in TABLES if t.name == name)
    for row in session.execute(table.query(study_id).execution_options(yield_per=2000)):
        yield row[0]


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


ExportFormat = Literal["csv", "parquet"]


def _n_objects(study: Study) -> int:
    return world_config(study_protocol(study).settings).n_objects


def export_study(
    factory: sessionmaker[Session],
    study_id: int,
    out_dir: Path,
    *,
    fmt: ExportFormat = "csv",
    sqlite_copy: bool = True,
    opt_in: Sequence[str] = (),
) -> list[Path]:
    """Write the export of `study_id` into `out_dir` from one snapshot; the files written.

    `fmt`: one CSV per table (the default) or one typed Parquet file per table. Both come
    with ``data_dictionary.csv``, ``datapackage.json`` and (`sqlite_copy`) ``study.sqlite3``.
    `opt_in` names the `OPT_IN_TABLES` to include (the interaction log); others never are.
    """
    if fmt not in ("csv", "parquet"):
        raise InvalidInput(f"unknown export format {fmt!r} (csv or parquet)")
    unknown = set(opt_in) - set(OPT_IN_TABLES)
    if unknown:
        raise InvalidInput(f"no optional table {sorted(unknown)} (one of {list(OPT_IN_TABLES)})")
    tables = [t for t in TABLES if not t.opt_in or t.name in opt_in]
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    resources: list[tuple[str, Path, list[ColumnDoc]]] = []
    with store_snapshot(factory) as snapshot:
        session = snapshot.session
        study = session.get(Study, study_id)
        if study is None:
            raise NotFound(f"study {study_id} does not exist")
        n_objects = _n_objects(study)
        dictionary: list[ColumnDoc] = []
        for table in tables:
            header = table_columns(table, n_objects)
            docs = document(table.name, header, table.model)
            path = out_dir / f"{table.name}.{fmt}"
            _write_table(fmt, path, docs, table_rows(session, table, study_id))
            dictionary += docs
            resources.append((table.name, path, docs))
        docs = document("results", RESULTS_COLUMNS)
        path = out_dir / f"results.{fmt}"
        _write_table(fmt, path, docs, iter(results_rows(session, study_id)))
        dictionary += docs
        resources.append(("results", path, docs))
        written += [p for _, p, _ in resources]
        path = out_dir / "data_dictionary.csv"
        write_csv(path, DICTIONARY_HEADER, dictionary_rows(dictionary))
        written.append(path)
        if sqlite_copy:
            path = out_dir / SQLITE_NAME
            write_sqlite_copy(
                {t.name: t.model for t in tables},
                path,
                lambda name: model_rows(session, name, study_id),
            )
            written.append(path)
        written.append(write_datapackage(out_dir, study, resources, written))
    return written


def _write_table(
    fmt: ExportFormat, path: Path, docs: Sequence[ColumnDoc], rows: Iterator[dict[str, Any]]
) -> None:
    if fmt == "parquet":
        from lfd_study.analysis.export_parquet import write_parquet

        write_parquet(path, docs, rows)
    else:
        write_csv(path, [d.column for d in docs], rows)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    """One CSV, streamed row by row, every cell through :func:`guard_cell`, atomically."""
    with atomic_open(path) as fh:
        writer = csv.writer(PacedFile(fh))
        writer.writerow(header)
        for record in rows:
            writer.writerow([guard_cell(record.get(k)) for k in header])


def write_datapackage(
    out_dir: Path,
    study: Study,
    resources: Sequence[tuple[str, Path, Sequence[ColumnDoc]]],
    written: Sequence[Path],
) -> Path:
    """``datapackage.json`` (Frictionless Data Package): the bundle describes itself."""
    entries: list[dict[str, Any]] = []
    for name, path, docs in resources:
        fields = [frictionless_field(d) for d in docs]
        entry: dict[str, Any] = {
            "name": name.replace("_", "-"),
            "path": path.name,
            "description": table_description(name),
            "schema": {"fields": fields, "missingValues": [""]},
        }
        if path.suffix == ".csv":
            entry.update(
                profile="tabular-data-resource", format="csv", mediatype="text/csv",
                encoding="utf-8",
            )  # fmt: skip
        else:
            entry.update(format="parquet", mediatype="application/vnd.apache.parquet")
        if any(d.column == "id" for d in docs):
            entry["schema"]["primaryKey"] = ["id"]
        entries.append(entry)
    extra = {p.name for p in written} - {p.name for _, p, _ in resources}
    for filename in sorted(extra):
        entries.append(
            {
                "name": filename.split(".")[0].replace("_", "-"),
                "path": filename,
                "description": OTHER_FILES.get(filename, ""),
            }
        )
    package = {
        "profile": "data-package",
        "name": f"lfd-study-{study.id}",
        "title": f"lfd-study export of study {study.id}: {study.name}",
        "description": (
            "A human-supervisor study of robot Learning from Demonstration (HC vs RC "
            f"sampling), protocol {study.protocol_name} version {study.protocol_version} "
            f"(sha256 {study.protocol_sha256}), initial states {study.state_set_version}. "
            "Participants are pseudonymous codes; no names, e-mails or link tokens."
        ),
        "created": utcnow().isoformat(),
        "version": lfd_study.__version__,
        "resources": entries,
    }
    path = out_dir / "datapackage.json"
    with atomic_open(path) as fh:
        json.dump(package, fh, indent=2, ensure_ascii=False)
        fh.write("\n")
    return path


SQLITE_NAME = "study.sqlite3"
OTHER_FILES = {
    "data_dictionary.csv": "Every column of every table: type, pandas dtype, unit, allowed "
    "values, derivation and description.",
    SQLITE_NAME: "The study's rows as a SQLite database (the schema of the store, other "
    "studies and secrets removed, timestamps with their UTC offset).",
}
