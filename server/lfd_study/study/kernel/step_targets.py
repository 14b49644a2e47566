"""What a group of step batches is checked against, read in one query per group.

A group commit at forty sessions checks ~40 batches against their trajectories (owner,
status, kind, highest stored t), their participants (code, status) and their studies'
horizons. Building those queries afresh each group — 40 ids coerced one by one into an IN
list, the ORM's compile step, a Study object loaded to look its protocol up — cost as much
as the database's work on the group's 240 inserted rows (issue 14). The statements here are
built once with an expanding parameter, run on the session's connection (Core: the values
come back through the columns' types, no ORM objects), and the horizon comes from the
protocol parsed once per process, named by its hash; a study is loaded only when its
protocol is not parsed yet.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache

from sqlalchemy import Select, Update, bindparam, func, select, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from lfd_study.db.models import (
    Participant,
    ParticipantStatus,
    Step,
    Study,
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
)
from lfd_study.study.kernel.plans import parsed_protocol_by_sha, study_protocol


@dataclass(frozen=True)
class StepTarget:
    """What checking a batch needs of its trajectory."""

    participant_id: int
    status: TrajectoryStatus
    kind: TrajectoryKind
    study_id: int
    participant_code: str
    participant_status: ParticipantStatus


@cache
def _targets_statement() -> Select[
    int, int, TrajectoryStatus, TrajectoryKind, int, str, ParticipantStatus, int | None, str
]:
    # A correlated max(t) per trajectory, not GROUP BY: both databases answer it from the
    # (trajectory_id, t) index in one probe, where GROUP BY scans every stored step.
    top = select(func.max(Step.t)).where(Step.trajectory_id == Trajectory.id)
    return (
        select(
            Trajectory.id,
            Trajectory.participant_id,
            Trajectory.status,
            Trajectory.kind,
            Participant.study_id,
            Participant.code,
            Participant.status,
            top.scalar_subquery(),
            Study.protocol_sha256,
        )
        .join(Participant, Participant.id == Trajectory.participant_id)
        .join(Study, Study.id == Participant.study_id)
        .where(Trajectory.id.in_(bindparam("ids", expanding=True)))
    )


def read_targets(
    session: Session, trajectory_ids: Iterable[int]
) -> tuple[dict[int, StepTarget], dict[int, int], dict[int, int]]:
    """Per trajectory id its target and its highest stored t (-1: none), and per study id
    its horizon; trajectories that do not exist are absent."""
    session.flush()  # what the ORM's autoflush would do before its own query
    rows = (
        session.connection()
        .execute(_targets_statement(), {"ids": sorted(set(trajectory_ids))})
        .all()
    )
    targets: dict[int, StepTarget] = {}
    tops: dict[int, int] = {}
    horizons: dict[int, int] = {}
    unparsed: set[int] = set()
    for tid, pid, status, kind, study_id, code, p_status, top, sha in rows:
        targets[tid] = StepTarget(pid, status, kind, study_id, code, p_status)
        tops[tid] = -1 if top is None else top
        if study_id not in horizons:
            protocol = parsed_protocol_by_sha(sha)
            if protocol is None:
                unparsed.add(study_id)
            else:
                horizons[study_id] = protocol.settings.horizon
    if unparsed:
        for study in session.scalars(select(Study).where(Study.id.in_(sorted(unparsed)))):
            horizons[study.id] = study_protocol(study).settings.horizon
    return targets, tops, horizons


@cache
def _touch_statement() -> Update:
    return (
        update(Participant)
        .where(Participant.id.in_(bindparam("ids", expanding=True)))
        .values(last_activity_at=bindparam("now"))
    )


def touch_participants(session: Session, participant_ids: Iterable[int], now: dt.datetime) -> None:
    """Set the participants' last activity to `now` (Core, as `read_targets`); a participant
    the session has loaded gets the value too, as the ORM's UPDATE would give it."""
    wanted = set(participant_ids)
    session.connection().execute(_touch_statement(), {"ids": sorted(wanted), "now": now})
    for obj in list(session.identity_map.values()):
        if isinstance(obj, Participant) and obj.id in wanted:
            set_committed_value(obj, "last_activity_at", now)
