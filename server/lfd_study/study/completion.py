"""How a participation ends on a panel: the code to enter, the redirect, self-withdrawal.

The protocol's ``completion`` gives a code per ending (completed, screened out, withdrawn)
and a redirect URL template; the template's fields are filled from the participant's own
panel parameters (URL-encoded), so ``…?cc={code}&pid={PROLIFIC_PID}`` works. A template
naming a parameter the participant did not arrive with is not followed (the page shows
the code and says so) rather than sending them to a broken URL.

A participant may withdraw themselves at any time, choosing whether their recorded data
are kept or deleted. It is the experimenter's withdrawal (`enrolment.set_participant_status`,
audited with the participant as actor) plus, when asked, the deletion of their data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal
from urllib.parse import quote

from sqlalchemy.orm import Session

from lfd_study.db.models import ConsentRecord, JobStatus, ParticipantStatus
from lfd_study.study import repository as repo
from lfd_study.study.enrolment import set_participant_status
from lfd_study.study.errors import Conflict, InvalidInput
from lfd_study.study.kernel.audit import audit, sha256_hex
from lfd_study.study.kernel.context import actor_of, context_of, get_participant
from lfd_study.study.protocol import ConsentPhase
from lfd_study.study.protocol_remote import template_fields
from lfd_study.study.recruitment import external_values

Ending = Literal["completed", "screened_out", "withdrawn"]
ENDINGS: dict[ParticipantStatus, Ending] = {
    ParticipantStatus.COMPLETED: "completed",
    ParticipantStatus.SCREENED_OUT: "screened_out",
    ParticipantStatus.WITHDRAWN: "withdrawn",
}


@dataclass(frozen=True)
class Completion:
    """What the last page shows: the code for this ending and where to go next."""

    ending: Ending
    code: str | None
    redirect_url: str | None
    redirect_delay_s: float
    #: Why a configured redirect is not followed (a missing panel parameter).
    redirect_problem: str | None


def completion_of(session: Session, participant_id: int) -> Completion | None:
    """The participant's ending, or None while the protocol is still running."""
    participant = get_participant(session, participant_id)
    ending = ENDINGS.get(participant.status)
    if ending is None:
        return None
    spec = context_of(session, participant).protocol.completion
    if spec is None:
        return Completion(ending, None, None, 0.0, None)
    code = {
        "completed": spec.code,
        "screened_out": spec.screen_out_code,
        "withdrawn": spec.withdrawal_code,
    }[ending]
    url, problem = None, None
    if spec.redirect_url is not None and code is not None:
        fields = {"code": code, **external_values(session, participant.id)}
        missing = [f for f in template_fields(spec.redirect_url) if f not in fields]
        if missing:
            problem = f"the link you arrived with had no {', '.join(missing)}"
        else:
            url = spec.redirect_url.format(**{k: quote(v, safe="") for k, v in fields.items()})
    return Completion(ending, code, url, spec.redirect_delay_s, problem)


@dataclass(frozen=True)
class Withdrawal:
    deleted: dict[str, int] | None
    #: Deletion was asked for but waits for a running job (the dashboard shows it).
    deletion_pending: bool


def withdraw_self(
    session: Session,
    participant_id: int,
    *,
    delete_data: bool,
    reason: str,
) -> Withdrawal:
    """The participant ends their participation; their data kept or deleted as they chose.

    The deletion is the experimenter's (`repository.delete_participant_data`): the
    participant row, its order and the audit log stay.
    """
    if len(reason) > 2000:
        raise InvalidInput("the reason is at most 2000 characters")
    participant = get_participant(session, participant_id)
    if participant.status in ENDINGS:
        raise Conflict(f"your participation has already ended ({participant.status.value})")
    actor = actor_of(participant)
    set_participant_status(
        session,
        participant_id,
        ParticipantStatus.WITHDRAWN,
        reason=reason or "withdrawn by the participant",
        actor=actor,
    )
    if not delete_data:
        return Withdrawal(None, False)
    if any(j.status == JobStatus.RUNNING for j in repo.participant_jobs(session, participant_id)):
        audit(
            session,
            actor,
            "participant.delete_requested",
            study_id=participant.study_id,
            participant_id=participant_id,
            reason="a job was running; the experimenter deletes once it has finished",
        )
        return Withdrawal(None, True)
    counts = repo.delete_participant_data(session, participant_id)
    audit(
        session,
        actor,
        "participant.delete_data",
        study_id=participant.study_id,
        participant_id=participant_id,
        reason=reason or "asked for by the participant on withdrawal",
        deleted=counts,
    )
    session.flush()
    return Withdrawal(counts, False)


@dataclass(frozen=True)
class ConsentCopy:
    """The consent a participant agreed to, for them to keep (REDCap gives one too)."""

    study_title: str
    participant_code: str
    version: str
    text: str
    given_at: str
    text_sha256: str


def consent_copies(session: Session, participant_id: int) -> list[ConsentCopy]:
    """Each consent the participant gave, with the very text shown (checked by its hash)."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    records = (
        session.query(ConsentRecord)
        .filter_by(participant_id=participant_id)
        .order_by(ConsentRecord.phase_index)
        .all()
    )
    out = []
    for record in records:
        planned = ctx.phase(record.phase_index)
        if planned is None or not isinstance(planned.phase, ConsentPhase):
            continue
        if sha256_hex(planned.phase.text) != record.text_sha256:
            continue  # not the text they saw: never hand out a different one
        out.append(
            ConsentCopy(
                study_title=ctx.protocol.title,
                participant_code=participant.code,
                version=record.consent_version,
                text=planned.phase.text,
                given_at=record.given_at.strftime("%Y-%m-%d %H:%M UTC"),
                text_sha256=record.text_sha256,
            )
        )
    return out
