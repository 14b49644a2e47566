"""Read models of a study's progress (the CLI's ``study status`` and the dashboard).

The counts shown here are the ones the phase machine acts on (:mod:`kernel.slots`), so
the dashboard can never say a participant has more demos than their policies were
trained on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy.orm import Session

from lfd_study.db.models import Job, JobKind, JobStatus, Participant, ParticipantStatus
from lfd_study.study import repository as repo
from lfd_study.study.kernel.context import ParticipantContext, context_of, get_study
from lfd_study.study.kernel.slots import demo_counts
from lfd_study.study.protocol import IterationPhase, PlannedPhase, TrainEvaluatePhase

OPEN_JOB_STATUSES = (JobStatus.QUEUED, JobStatus.RUNNING)


def order_key(order: Sequence[str]) -> str:
    """A block order as the counterbalancing tables count it."""
    return " → ".join(order) or "-"


#: How many of a participant's latest human steps the live round-trip p95 is taken over.
RECENT_STEPS = 300


@dataclass(frozen=True)
class ParticipantProgress:
    """Where a participant stands, as the dashboard's progress table shows it."""

    participant: Participant
    block_order: list[str]
    phases_total: int
    current: PlannedPhase | None
    demos: dict[str, int]
    #: Slots of the current phase filled so far.
    demos_in_phase: int
    #: Active, in a phase that needs a policy, and a job of theirs is still open.
    waiting_for_training: bool
    #: Their training jobs still queued or running.
    training: list[Job]
    has_session: bool
    #: The 95th percentile of their recent human steps' round trips (ms), None before any,
    #: and whether it exceeds the protocol's threshold (latency is a covariate).
    round_trip_p95_ms: float | None = None
    latency_flagged: bool = False


def _demos(session: Session, ctx: ParticipantContext) -> dict[str, int]:
    """Kept demos per condition of the participant's protocol (HG only where it runs)."""
    counts = demo_counts(session, ctx.participant.id)
    return {c: counts[c] for c in ctx.protocol.conditions}


def participant_progress(
    session: Session, participant: Participant, jobs: Sequence[Job]
) -> ParticipantProgress:
    """`participant`'s progress; `jobs` are all of their jobs (fetched once per page)."""
    ctx: ParticipantContext = context_of(session, participant)
    current = ctx.current
    open_jobs = [j for j in jobs if j.status in OPEN_JOB_STATUSES]
    needs_policy = current is not None and isinstance(
        current.phase, IterationPhase | TrainEvaluatePhase
    )
    in_phase = repo.phase_trajectories(session, participant.id, participant.phase_index)
    trips = repo.recent_round_trips(session, participant.id, RECENT_STEPS)
    p95 = float(np.percentile(trips, 95)) if trips else None
    return ParticipantProgress(
        participant=participant,
        block_order=ctx.order,
        phases_total=len(ctx.plan),
        current=current,
        demos=_demos(session, ctx),
        demos_in_phase=sum(1 for t in in_phase if t.kept),
        waiting_for_training=(
            participant.status == ParticipantStatus.ACTIVE and needs_policy and bool(open_jobs)
        ),
        training=[j for j in open_jobs if j.kind == JobKind.TRAIN_POLICY],
        has_session=repo.active_session(session, participant.id) is not None,
        round_trip_p95_ms=p95,
        latency_flagged=p95 is not None and p95 > ctx.protocol.settings.latency_flag_ms,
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
        key = order_key(ctx.order)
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
                demos=_demos(session, ctx),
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
