"""What the dashboard does, over the study: studies, enrolment, progress, replays.

Writes and rules go through `lfd_study.study` (which validates and audits); this module
maps its read models onto the dashboard's schemas. Like the study, nothing here commits:
the request's session dependency does, after the handler returned.
"""

from __future__ import annotations

import io
from collections.abc import Collection, Sequence
from typing import Any, Literal

import segno
from sqlalchemy.orm import Session

from lfd_study.api.admin import protocols
from lfd_study.api.admin import repository as repo
from lfd_study.api.admin.auth import AdminIdentity
from lfd_study.api.admin.schemas import (
    AuditEventOut,
    AuditPageOut,
    CounterbalanceOut,
    CounterbalanceRow,
    EnrolmentOut,
    EvaluateOut,
    FailedJobOut,
    JobOut,
    ParticipantDetailOut,
    ParticipantProgressOut,
    PolicyOut,
    ProgressOut,
    StudyDetailOut,
    StudyOut,
    TrajectoryRowOut,
)
from lfd_study.db.models import (
    Job,
    JobKind,
    JobStatus,
    OrderAssignment,
    Participant,
    ParticipantStatus,
    Study,
    utcnow,
)
from lfd_study.study import enrolment
from lfd_study.study import repository as study_repo
from lfd_study.study.enrolment import set_participant_status
from lfd_study.study.errors import Conflict, InvalidInput, NotFound
from lfd_study.study.kernel.audit import audit
from lfd_study.study.kernel.context import get_study
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.status import order_key, participant_progress
from lfd_study.study.training.jobs import request_evaluation
from lfd_study.study.training.queue import retry_job as queue_retry_job

# ---------------------------------------------------------------------------------- studies


def _study_out(study: Study, participants: int) -> StudyOut:
    protocol = study_protocol(study)
    return StudyOut(
        id=study.id,
        name=study.name,
        protocol_name=study.protocol_name,
        protocol_version=study.protocol_version,
        protocol_sha256=study.protocol_sha256,
        created_at=study.created_at,
        participants=participants,
        blocks=list(protocol.block_ids),
    )


def list_studies(session: Session) -> list[StudyOut]:
    return [_study_out(s, n) for s, n in repo.studies_with_counts(session)]


def create_study(
    session: Session,
    admin: AdminIdentity,
    *,
    library_file: str | None,
    upload_name: str | None,
    upload_text: str | None,
    name: str | None,
) -> StudyOut:
    protocol, text = protocols.load_protocol_choice(library_file, upload_name, upload_text)
    study = enrolment.create_study(
        session, protocol, text, name=(name or "").strip() or None, actor=admin.actor
    )
    return _study_out(study, 0)


def _order_row(p: Participant, a: OrderAssignment) -> CounterbalanceRow:
    return CounterbalanceRow(
        participant_id=p.id,
        code=p.code,
        enrol_seq=p.enrol_seq,
        block_order=[str(b) for b in a.block_order],
        order_index=a.order_index,
        source=a.source,
        reason=a.reason,
        assigned_at=a.assigned_at,
    )


def counterbalance(session: Session, study: Study) -> CounterbalanceOut:
    participants = study_repo.participants_of(session, study.id)
    by_id = {p.id: p for p in participants}
    current: dict[int, OrderAssignment] = {}
    for a in repo.order_history(session, list(by_id)):
        current[a.participant_id] = a  # ordered by seq: the last one is current
    rows = [_order_row(by_id[pid], a) for pid, a in current.items()]
    rows.sort(key=lambda r: r.enrol_seq)
    counts: dict[str, int] = {}
    for r in rows:
        key = order_key(r.block_order)
        counts[key] = counts.get(key, 0) + 1
    return CounterbalanceOut(
        blocks=list(study_protocol(study).block_ids), rows=rows, order_counts=counts
    )


def study_detail(session: Session, study_id: int) -> StudyDetailOut:
    study = get_study(session, study_id)
    protocol = study_protocol(study)
    phases = []
    for p in protocol.phases:
        entry: dict[str, Any] = {"id": p.id, "kind": p.kind, "title": p.title}
        if hasattr(p, "n"):
            entry["n"] = p.n
        if hasattr(p, "blocks"):
            entry["blocks"] = [
                {"id": b.id, "condition": b.condition, "phases": [q.id for q in b.phases]}
                for b in p.blocks
            ]
        phases.append(entry)
    return StudyDetailOut(
        study=_study_out(study, repo.participant_count(session, study_id)),
        settings=protocol.settings.model_dump(mode="json"),
        phases=phases,
        counterbalance=counterbalance(session, study),
    )


def qr_svg(link: str) -> str:
    buffer = io.BytesIO()
    segno.make(link, error="m").save(buffer, kind="svg", scale=3, border=2, xmldecl=False)
    return buffer.getvalue().decode()


def enrol(
    session: Session, admin: AdminIdentity, study_id: int, n: int, base_url: str
) -> list[EnrolmentOut]:
    """Enrol `n`; the links (tokens) exist only in this answer — the store keeps hashes."""
    out = []
    for e in enrolment.enrol(session, study_id, n, actor=admin.actor):
        link = f"{base_url.rstrip('/')}/p/{e.token}"
        out.append(
            EnrolmentOut(
                participant_id=e.participant_id,
                code=e.code,
                block_order=list(e.block_order),
                link=link,
                qr_svg=qr_svg(link),
            )
        )
    return out


# --------------------------------------------------------------------------------- progress


def _job_out(job: Job) -> JobOut:
    return JobOut(
        id=job.id,
        kind=job.kind.value,
        status=job.status.value,
        attempts=job.attempts,
        max_attempts=job.max_attempts,
        not_before=job.not_before,
        participant_id=job.participant_id,
        progress=job.progress,
        error=(job.error or "")[-2000:] or None,
        created_at=job.created_at,
        finished_at=job.finished_at,
    )


def _progress(
    session: Session, p: Participant, jobs: Sequence[Job], live_ids: Collection[int]
) -> ParticipantProgressOut:
    view = participant_progress(session, p, jobs)
    current = view.current
    if p.id in live_ids:
        connection: Literal["teleop", "session", "offline"] = "teleop"
    elif view.has_session:
        connection = "session"
    else:
        connection = "offline"
    recording = repo.recording_trajectory(session, p.id)
    return ParticipantProgressOut(
        participant_id=p.id,
        code=p.code,
        status=p.status.value,
        block_order=view.block_order,
        phase_index=p.phase_index,
        phases_total=view.phases_total,
        phase_id=current.phase.id if current else None,
        phase_kind=current.phase.kind if current else None,
        block_id=current.block_id if current else None,
        demos=view.demos,
        demos_in_phase=view.demos_in_phase,
        waiting_for_training=view.waiting_for_training,
        training=[_job_out(j) for j in view.training],
        last_activity_at=p.last_activity_at,
        connection=connection,
        recording_trajectory_id=recording.id if recording else None,
        round_trip_p95_ms=view.round_trip_p95_ms,
        latency_flagged=view.latency_flagged,
    )


def progress(session: Session, study_id: int, live_ids: Collection[int]) -> ProgressOut:
    get_study(session, study_id)  # 404 for an unknown study
    participants = study_repo.participants_of(session, study_id)
    jobs = repo.jobs_of_participants(session, [p.id for p in participants])
    by_participant: dict[int, list[Job]] = {}
    counts: dict[str, int] = {}
    codes = {p.id: p.code for p in participants}
    failed = [
        FailedJobOut(job=_job_out(j), participant_code=codes.get(j.participant_id or 0))
        for j in jobs
        if j.status == JobStatus.FAILED
    ]
    for j in jobs:
        if j.participant_id is not None:
            by_participant.setdefault(j.participant_id, []).append(j)
        counts[j.status.value] = counts.get(j.status.value, 0) + 1
    return ProgressOut(
        study_id=study_id,
        at=utcnow(),
        participants=[
            _progress(session, p, by_participant.get(p.id, []), live_ids) for p in participants
        ],
        jobs=counts,
        failed_jobs=failed,
    )


def participant_and_study(session: Session, participant_id: int) -> tuple[Participant, Study]:
    p = study_repo.get_participant(session, participant_id)
    if p is None:
        raise NotFound(f"participant {participant_id} does not exist")
    study = get_study(session, p.study_id)
    return p, study


def participant_detail(
    session: Session, participant_id: int, live_ids: Collection[int]
) -> ParticipantDetailOut:
    p, _ = participant_and_study(session, participant_id)
    jobs = study_repo.participant_jobs(session, p.id)
    trajectories = study_repo.participant_trajectories(session, p.id)
    ids = [t.id for t in trajectories]
    steps = repo.step_counts(session, ids)
    labels = repo.labelled_counts(session, ids)
    policies = study_repo.participant_policies(session, p.id)
    stats = repo.evaluation_stats(session, [pol.id for pol in policies])
    eval_jobs = [j for j in jobs if j.kind == JobKind.EVALUATE_POLICY]
    history = [_order_row(p, a) for a in repo.order_history(session, [p.id])]
    return ParticipantDetailOut(
        progress=_progress(session, p, jobs, live_ids),
        order_history=history,
        trajectories=[
            TrajectoryRowOut(
                id=t.id,
                kind=t.kind.value,
                phase_index=t.phase_index,
                phase_id=t.phase_id,
                conditions=[str(c) for c in t.conditions],
                iteration=t.iteration,
                slot=t.slot,
                attempt=t.attempt,
                status=t.status.value,
                success=t.success,
                kept=t.kept,
                discard_reason=t.discard_reason,
                steps=steps.get(t.id, 0),
                labels=labels.get(t.id, 0),
                started_at=t.started_at,
                finished_at=t.finished_at,
            )
            for t in trajectories
        ],
        policies=[
            PolicyOut(
                id=pol.id,
                condition=pol.condition,
                iteration=pol.iteration,
                n_demos=pol.n_demos,
                preset=pol.preset,
                weights_sha256=pol.weights_sha256,
                code_version=pol.code_version,
                created_at=pol.created_at,
                training_metrics=pol.training_metrics,
                evaluations=stats.get(pol.id, (0, 0))[0],
                successes=stats.get(pol.id, (0, 0))[1],
                success_rate=(
                    stats[pol.id][1] / stats[pol.id][0] if stats.get(pol.id, (0, 0))[0] else None
                ),
                evaluation_jobs=[
                    _job_out(j) for j in eval_jobs if pol.id in j.payload.get("policy_ids", [])
                ],
            )
            for pol in policies
        ],
        jobs=[_job_out(j) for j in jobs],
    )


def set_status(
    session: Session, admin: AdminIdentity, participant_id: int, status: str, reason: str
) -> None:
    """Pause, resume or withdraw; withdrawn data is kept (and left out of the analysis)."""
    set_participant_status(
        session, participant_id, ParticipantStatus(status), reason=reason, actor=admin.actor
    )


def override_order(
    session: Session, admin: AdminIdentity, participant_id: int, order: list[str], reason: str
) -> None:
    enrolment.override_order(session, participant_id, order, reason=reason, actor=admin.actor)


def delete_withdrawn_data(
    session: Session, admin: AdminIdentity, participant_id: int, confirm_code: str, reason: str
) -> dict[str, int]:
    """On request, delete a withdrawn participant's data (audited; the audit log stays).

    Only after withdrawal, only with the participant's code typed as confirmation, and not
    while one of their jobs is running (a worker would write results back afterwards).
    """
    p, _ = participant_and_study(session, participant_id)
    if p.status != ParticipantStatus.WITHDRAWN:
        raise Conflict(f"participant {p.code} must be withdrawn before their data is deleted")
    if confirm_code != p.code:
        raise InvalidInput(f"type the participant's code ({p.code}) to confirm the deletion")
    if any(j.status == JobStatus.RUNNING for j in study_repo.participant_jobs(session, p.id)):
        raise Conflict(f"a job of {p.code} is running; delete once it has finished")
    counts = study_repo.delete_participant_data(session, p.id)
    audit(
        session,
        admin.actor,
        "participant.delete_data",
        study_id=p.study_id,
        participant_id=p.id,
        reason=reason,
        deleted=counts,
    )
    session.flush()
    return counts


# ------------------------------------------------------------------------------ evaluations


def rerun_evaluation(session: Session, admin: AdminIdentity, policy_id: int) -> EvaluateOut:
    """Ask for a policy's evaluation (audited; the rule is `request_evaluation`'s)."""
    policy = repo.get_policy(session, policy_id)
    if policy is None:
        raise NotFound(f"policy {policy_id} does not exist")
    job, queued = request_evaluation(session, policy, actor=admin.actor)
    return EvaluateOut(job=_job_out(job), queued=queued)


def retry_job(session: Session, admin: AdminIdentity, job_id: int, reason: str) -> JobOut:
    """Queue a job that failed for good again (audited; the rule is the queue's)."""
    return _job_out(queue_retry_job(session, job_id, actor=admin.actor, reason=reason))


# ------------------------------------------------------------------------------------ audit


def audit_page(
    session: Session, study_id: int | None, before_id: int | None, limit: int
) -> AuditPageOut:
    if study_id is not None:
        get_study(session, study_id)
    rows = repo.audit_page(session, study_id, before_id, limit)
    return AuditPageOut(
        events=[
            AuditEventOut(
                id=r.id,
                at=r.at,
                actor=r.actor,
                action=r.action,
                study_id=r.study_id,
                participant_id=r.participant_id,
                details=r.details,
            )
            for r in rows
        ],
        next_before_id=rows[-1].id if len(rows) == limit else None,
    )
