"""Studies and their participants: creating a study, enrolling, order overrides, status.

A study freezes its protocol (validated snapshot, SHA-256, source text) and the version of
the initial-state sampler. Participants get a link token shown once (only its hash is
stored) and a counterbalanced block order fixed by their enrolment number; experimenters'
changes to either are audited.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    FINAL_STATUSES,
    OrderAssignment,
    Participant,
    ParticipantStatus,
    PhaseProgress,
    Study,
    TrajectoryStatus,
)
from lfd_study.study import repository as repo
from lfd_study.study.counterbalance import block_orders, order_for
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.kernel.audit import (
    SYSTEM,
    TOKEN_BYTES,
    audit,
    token_hash,
)
from lfd_study.study.kernel.context import (
    context_of,
    end_session,
    get_participant,
    get_study,
)
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.kernel.streams import check_protocol_reach
from lfd_study.study.kernel.trajectories import (
    mark_incomplete,
)
from lfd_study.study.protocol import (
    Protocol,
)
from lfd_study.study.sim_setup import sampled_state_set, world_config


@dataclass(frozen=True)
class Enrolment:
    participant_id: int
    code: str
    token: str
    block_order: list[str]


def create_study(
    session: Session,
    protocol: Protocol,
    source: str,
    *,
    name: str | None = None,
    actor: str = SYSTEM,
) -> Study:
    """Freeze `protocol` (validated snapshot + SHA-256 + source text) into a new study.

    A protocol whose horizon reaches too few piles is refused here, before anything is
    stored (`kernel.streams.check_protocol_reach`; the rest are resampled per slot)."""
    check_protocol_reach(world_config(protocol.settings))
    study = Study(
        name=name or protocol.title,
        protocol_name=protocol.name,
        protocol_version=protocol.version,
        protocol_snapshot=json.loads(protocol.canonical_json()),
        protocol_sha256=protocol.sha256(),
        protocol_source=source,
        seed=protocol.settings.seed,
        state_set_version=sampled_state_set(),
    )
    session.add(study)
    session.flush()
    audit(
        session,
        actor,
        "study.create",
        study_id=study.id,
        protocol=protocol.name,
        protocol_sha256=study.protocol_sha256,
    )
    return study


def enrol(session: Session, study_id: int, n: int = 1, *, actor: str = SYSTEM) -> list[Enrolment]:
    """Enrol `n` participants with balanced block orders; returns their link tokens.

    The token is returned once and only its SHA-256 is stored. The order comes from the
    participant's enrolment sequence number, so it is deterministic and never recomputed.
    """
    if n < 1 or n > 1000:
        raise InvalidInput("n must be between 1 and 1000")
    study = get_study(session, study_id)
    protocol = study_protocol(study)
    seq = repo.next_enrol_seq(session, study_id)
    out: list[Enrolment] = []
    for i in range(n):
        token = secrets.token_urlsafe(TOKEN_BYTES)
        index, _ = order_for(protocol.block_ids, seq + i)
        out.append(enrol_one(session, study, seq + i, index, token, actor=actor))
    session.flush()
    return out


def enrol_one(
    session: Session,
    study: Study,
    enrol_seq: int,
    order_index: int,
    token: str,
    *,
    actor: str,
    source: str = "balanced",
) -> Enrolment:
    """One participant number `enrol_seq` in the balanced cycle's row `order_index`.

    The one place a participant row is made: by the experimenter's batch (:func:`enrol`,
    row from the sequence number) and by the self-enrolling link (`study.recruitment`,
    the least-filled row).
    """
    protocol = study_protocol(study)
    order = block_orders(protocol.block_ids)[order_index]
    participant = Participant(
        study_id=study.id,
        code=f"P{enrol_seq + 1:03d}",
        enrol_seq=enrol_seq,
        token_sha256=token_hash(token),
        phase_index=0,
    )
    session.add(participant)
    session.flush()
    session.add(
        OrderAssignment(
            participant_id=participant.id,
            seq=0,
            block_order=order,
            order_index=order_index,
            source=source,
        )
    )
    first = protocol.plan(order)[0]
    session.add(
        PhaseProgress(
            participant_id=participant.id,
            phase_index=0,
            phase_id=first.phase.id,
            kind=first.phase.kind,
            block_id=first.block_id,
        )
    )
    audit(
        session,
        actor,
        "participant.enrol",
        study_id=study.id,
        participant_id=participant.id,
        code=participant.code,
        block_order=order,
        order_index=order_index,
        source=source,
    )
    return Enrolment(participant.id, participant.code, token, order)


def participant_for_token(session: Session, token: str) -> Participant:
    """The participant a link token belongs to (tokens are compared by hash only)."""
    if not token or len(token) > 200:
        raise NotFound("unknown participant link")
    participant = repo.participant_by_token_hash(session, token_hash(token))
    if participant is None:
        raise NotFound("unknown participant link")
    return participant


def override_order(
    session: Session,
    participant_id: int,
    block_order: Sequence[str],
    *,
    reason: str,
    actor: str,
) -> OrderAssignment:
    """An experimenter's change of a participant's block order (audited, history kept).

    Refused once the participant has entered the counterbalanced part: their data so far
    would no longer match the order on record.
    """
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    if sorted(block_order) != sorted(ctx.protocol.block_ids):
        raise InvalidInput(
            f"block order {list(block_order)} is not a permutation of "
            f"{list(ctx.protocol.block_ids)}"
        )
    if not reason.strip():
        raise InvalidInput("an order override needs a reason")
    first_block = next((p.index for p in ctx.plan if p.block_id is not None), None)
    if first_block is not None and participant.phase_index >= first_block:
        raise Conflict(f"participant {participant.code} has already started the blocks")
    current = repo.current_order(session, participant_id)
    seq = current.seq + 1 if current else 0
    assignment = OrderAssignment(
        participant_id=participant_id,
        seq=seq,
        block_order=list(block_order),
        order_index=None,
        source="override",
        reason=reason,
    )
    session.add(assignment)
    audit(
        session,
        actor,
        "participant.order_override",
        study_id=participant.study_id,
        participant_id=participant_id,
        previous=current.block_order if current else None,
        block_order=list(block_order),
        reason=reason,
    )
    session.flush()
    return assignment


def set_participant_status(
    session: Session,
    participant_id: int,
    status: ParticipantStatus,
    *,
    reason: str,
    actor: str,
) -> Participant:
    """Pause, resume, withdraw or screen out a participant (data is kept, audited)."""
    participant = get_participant(session, participant_id)
    if participant.status in FINAL_STATUSES:
        raise Conflict(f"participant {participant.code} is {participant.status.value}")
    if status == ParticipantStatus.COMPLETED:
        raise InvalidInput("completion is reached by finishing the protocol")
    previous = participant.status
    participant.status = status
    if status in (ParticipantStatus.WITHDRAWN, ParticipantStatus.SCREENED_OUT):
        for traj in repo.phase_trajectories(session, participant.id, participant.phase_index):
            if traj.status == TrajectoryStatus.RECORDING:
                mark_incomplete(traj, status.value)
        active = repo.active_session(session, participant.id)
        if active is not None:
            end_session(active, status.value)
    audit(
        session,
        actor,
        "participant.status",
        study_id=participant.study_id,
        participant_id=participant.id,
        previous=previous.value,
        status=status.value,
        reason=reason,
    )
    session.flush()
    return participant
