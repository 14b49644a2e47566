"""Informed consent: recorded with the version and a hash of the text that was shown."""

from __future__ import annotations

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    ConsentRecord,
)
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
)
from lfd_study.study.kernel.audit import (
    audit,
    sha256_hex,
)
from lfd_study.study.kernel.context import (
    actor_of,
    context_of,
    get_participant,
    require_phase,
    touch,
)
from lfd_study.study.progress import (
    WriteAck,
    advance,
)
from lfd_study.study.protocol import (
    ConsentPhase,
)


def give_consent(session: Session, participant_id: int, phase_index: int, version: str) -> WriteAck:
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    existing = (
        session.query(ConsentRecord)
        .filter_by(participant_id=participant_id, phase_index=phase_index)
        .one_or_none()
    )
    if existing is not None:
        if existing.consent_version != version:
            raise Conflict(f"consent already given for version {existing.consent_version}")
        return WriteAck(duplicate=True)
    planned = require_phase(ctx, phase_index, (ConsentPhase,))
    assert isinstance(planned.phase, ConsentPhase)
    if version != planned.phase.version:
        raise InvalidInput(
            f"consent version {version!r} is not the protocol's {planned.phase.version!r}"
        )
    session.add(
        ConsentRecord(
            participant_id=participant_id,
            phase_index=phase_index,
            consent_version=version,
            text_sha256=sha256_hex(planned.phase.text),
        )
    )
    audit(
        session,
        actor_of(participant),
        "consent.give",
        study_id=participant.study_id,
        participant_id=participant_id,
        version=version,
    )
    touch(participant)
    advance(session, ctx)
    return WriteAck(duplicate=False)
