"""Questionnaires: a whole page of answers stored at once, validated against the protocol.

The items the browser shows (a questionnaire task's ``ScaleItem``s) and the validation of
answers read the same protocol items, so every limit the protocol sets (scale, step, text
length) is the one the browser enforces and the one the server checks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    QuestionnaireAnswer,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    WrongPhase,
)
from lfd_study.study.kernel.context import (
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
    QuestionnairePhase,
)


def answer_questionnaire(
    session: Session,
    participant_id: int,
    phase_index: int,
    answers: Mapping[str, Any],
) -> WriteAck:
    """Store a whole questionnaire page at once (validated against the protocol's items)."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = ctx.phase(phase_index)
    if planned is None or not isinstance(planned.phase, QuestionnairePhase):
        raise WrongPhase(f"phase {phase_index} is not a questionnaire")
    phase = planned.phase
    cleaned = _validate_answers(phase, answers)
    stored = repo.questionnaire_answers(session, participant_id, phase_index)
    if stored:
        previous = {a.item_id: (a.value if a.text_value is None else a.text_value) for a in stored}
        if previous != cleaned:
            raise Conflict(f"questionnaire {phase.id} was already answered differently")
        return WriteAck(duplicate=True)
    require_phase(ctx, phase_index, (QuestionnairePhase,))
    now = utcnow()
    for item_id, value in cleaned.items():
        session.add(
            QuestionnaireAnswer(
                participant_id=participant_id,
                phase_index=phase_index,
                phase_id=phase.id,
                questionnaire=phase.questionnaire,
                block_id=planned.block_id,
                item_id=item_id,
                value=value if isinstance(value, float) else None,
                text_value=value if isinstance(value, str) else None,
                answered_at=now,
            )
        )
    touch(participant)
    advance(session, ctx)
    return WriteAck(duplicate=False)


def _validate_answers(phase: QuestionnairePhase, answers: Mapping[str, Any]) -> dict[str, Any]:
    if not isinstance(answers, Mapping):
        raise InvalidInput("answers must be an object of item id → value")
    items = {i.id: i for i in phase.scale_items()}
    unknown = sorted(set(answers) - set(items))
    if unknown:
        raise InvalidInput(f"unknown questionnaire items {unknown}")
    cleaned: dict[str, Any] = {}
    for item_id, item in items.items():
        value = answers.get(item_id)
        if value is None or (isinstance(value, str) and item.type == "text" and not value.strip()):
            if item.required:
                raise InvalidInput(f"item {item_id!r} needs an answer")
            continue
        if item.type == "text":
            if not isinstance(value, str):
                raise InvalidInput(f"item {item_id!r} needs text")
            if len(value) > item.max_length:
                raise InvalidInput(f"item {item_id!r} is longer than {item.max_length} characters")
            cleaned[item_id] = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidInput(f"item {item_id!r} needs a number")
        x = float(value)
        if not math.isfinite(x) or x < item.min or x > item.max:
            raise InvalidInput(f"item {item_id!r}={value} is outside [{item.min}, {item.max}]")
        if abs((x - item.min) / item.step - round((x - item.min) / item.step)) > 1e-9:
            raise InvalidInput(f"item {item_id!r}={value} is not on the scale's step {item.step}")
        cleaned[item_id] = x
    return cleaned
