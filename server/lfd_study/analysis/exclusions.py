"""Who the analysis leaves out, and why — decided by rules, not by looking at outcomes.

Always excluded: withdrawn participants (their choice) and participants screened out by a
check (they never reached the data). On top, the protocol's ``exclusions`` (fixed when the
study was created, so a preregistration can name them): more failed attention items than
``max_attention_failures``, or more kept trajectories recorded while the tab was hidden
than ``max_hidden_trajectories``. The report and the dashboard print each excluded code
with its reason.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from lfd_study.db import models as m
from lfd_study.study import repository as repo
from lfd_study.study.checks import attention_failures
from lfd_study.study.interactions import events_of, hidden_trajectories
from lfd_study.study.protocol import Protocol, protocol_from_snapshot

STATUS_REASONS = {
    m.ParticipantStatus.WITHDRAWN: "withdrawn",
    m.ParticipantStatus.SCREENED_OUT: "screened out by a check",
}


def rule_reasons(session: Session, protocol: Protocol, participant_id: int) -> list[str]:
    """The protocol's exclusion rules this participant breaks, in words."""
    rules = protocol.exclusions
    reasons = []
    if rules.max_attention_failures is not None:
        failed = attention_failures(session, protocol, participant_id)
        if failed > rules.max_attention_failures:
            reasons.append(
                f"{failed} attention check{'s' if failed != 1 else ''} failed "
                f"(rule: at most {rules.max_attention_failures})"
            )
    if rules.max_hidden_trajectories is not None:
        kept = [t for t in repo.participant_trajectories(session, participant_id) if t.kept]
        hidden = len(hidden_trajectories(kept, events_of(session, participant_id)))
        if hidden > rules.max_hidden_trajectories:
            reasons.append(
                f"{hidden} trajector{'ies' if hidden != 1 else 'y'} recorded while the tab was "
                f"hidden (rule: at most {rules.max_hidden_trajectories})"
            )
    return reasons


def participants_with_reasons(
    session: Session, study_id: int
) -> tuple[dict[int, str], dict[str, str]]:
    """(included id → code, excluded code → reason) for the study, in enrolment order."""
    study = session.get(m.Study, study_id)
    protocol = None
    if study is not None:
        try:
            protocol = protocol_from_snapshot(dict(study.protocol_snapshot))
        except ValueError:
            protocol = None  # an unreadable snapshot: only the statuses decide
    rows = session.execute(
        select(m.Participant.id, m.Participant.code, m.Participant.status)
        .where(m.Participant.study_id == study_id)
        .order_by(m.Participant.enrol_seq)
    ).all()
    included: dict[int, str] = {}
    excluded: dict[str, str] = {}
    for pid, code, status in rows:
        if status in STATUS_REASONS:
            excluded[code] = STATUS_REASONS[status]
            continue
        reasons = rule_reasons(session, protocol, pid) if protocol is not None else []
        if reasons:
            excluded[code] = "; ".join(reasons)
        else:
            included[pid] = code
    return included, excluded
