"""Read models of a study's progress (the CLI's ``study status`` and the dashboard)."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from lfd_study.study import repository as repo
from lfd_study.study.kernel.context import (
    context_of,
    get_study,
)
from lfd_study.study.kernel.slots import (
    demo_counts,
)


@dataclass(frozen=True)
class ParticipantSummary:
    participant_id: int
    code: str
    status: str
    block_order: list[str]
    phase_index: int
    phase_id: str | None
    demos: dict[str, int]
    policies: int
    evaluations_complete: int


@dataclass(frozen=True)
class StudyStatus:
    study_id: int
    name: str
    protocol: str
    protocol_sha256: str
    participants: list[ParticipantSummary]
    order_counts: dict[str, int]
    jobs: dict[str, int]


def study_status(session: Session, study_id: int) -> StudyStatus:
    study = get_study(session, study_id)
    summaries: list[ParticipantSummary] = []
    order_counts: dict[str, int] = {}
    jobs: dict[str, int] = {}
    for participant in repo.participants_of(session, study_id):
        ctx = context_of(session, participant)
        key = " → ".join(ctx.order) or "-"
        order_counts[key] = order_counts.get(key, 0) + 1
        policies = repo.participant_policies(session, participant.id)
        evaluated = sum(1 for p in policies if repo.evaluation_count(session, p.id) > 0)
        current = ctx.current
        summaries.append(
            ParticipantSummary(
                participant_id=participant.id,
                code=participant.code,
                status=participant.status.value,
                block_order=ctx.order,
                phase_index=participant.phase_index,
                phase_id=current.phase.id if current else None,
                demos=demo_counts(session, participant.id),
                policies=len(policies),
                evaluations_complete=evaluated,
            )
        )
        for job in repo.participant_jobs(session, participant.id):
            jobs[job.status.value] = jobs.get(job.status.value, 0) + 1
    return StudyStatus(
        study_id=study.id,
        name=study.name,
        protocol=study.protocol_name,
        protocol_sha256=study.protocol_sha256,
        participants=summaries,
        order_counts=order_counts,
        jobs=jobs,
    )
