"""Checks as protocol phases: the comprehension quiz, the device check, attention items.

- The quiz is a phase: every attempt is a ``check_results`` row; a passed attempt leaves
  the phase, a failed one shows which answers were wrong, and the ``max_attempts``-th
  failure screens the participant out (status ``screened_out``, the protocol's screen-out
  code, audited). The browser sends the attempt number it answers, so a resend is
  acknowledged as a duplicate instead of counting as a second failure.
- The device check (before the first demonstration) is judged here against the
  protocol's thresholds, from what the browser measured; the result is stored with the
  attempt, so the analyst sees who struggled with their setup.
- Attention items are Likert items with ``attention_expected``; their failures are
  counted by :func:`attention_failures` for the exclusion rules.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from lfd_study.db.models import ParticipantStatus, QuestionnaireAnswer
from lfd_study.db.remote_models import CheckResult
from lfd_study.study import repository as repo
from lfd_study.study.enrolment import set_participant_status
from lfd_study.study.errors import InvalidInput, WrongPhase
from lfd_study.study.kernel.context import (
    actor_of,
    context_of,
    get_participant,
    require_active,
    require_phase,
    touch,
)
from lfd_study.study.progress import advance
from lfd_study.study.protocol import Protocol, QuestionnairePhase
from lfd_study.study.protocol_items import LikertItem
from lfd_study.study.protocol_remote import DeviceCheckSpec, QuizPhase


@dataclass(frozen=True)
class QuizOutcome:
    passed: bool
    wrong: tuple[str, ...]
    attempts_left: int
    screened_out: bool
    duplicate: bool


def answer_quiz(
    session: Session,
    participant_id: int,
    phase_index: int,
    attempt: int,
    answers: Mapping[str, int],
) -> QuizOutcome:
    """Mark one attempt at the quiz; advance, allow a retry or screen out."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = ctx.phase(phase_index)
    if planned is None or not isinstance(planned.phase, QuizPhase):
        raise WrongPhase(f"phase {phase_index} is not a quiz")
    quiz = planned.phase
    previous = list(repo.check_attempts(session, participant_id, phase_index))
    if attempt < len(previous):
        done = previous[attempt]
        if done.details.get("answers") != dict(answers):
            raise WrongPhase(f"attempt {attempt + 1} was already answered differently")
        return _outcome(done, quiz, attempt, participant.status, duplicate=True)
    require_phase(ctx, phase_index, (QuizPhase,))
    if attempt != len(previous):
        raise WrongPhase(f"this is attempt {len(previous) + 1}, not {attempt + 1}")
    expected = {q.id for q in quiz.questions}
    if set(answers) != expected:
        raise InvalidInput(f"answer every question: {sorted(expected)}")
    wrong = []
    for q in quiz.questions:
        choice = answers[q.id]
        if not 0 <= choice < len(q.options):
            raise InvalidInput(f"question {q.id!r} has {len(q.options)} options")
        if choice != q.correct:
            wrong.append(q.id)
    row = CheckResult(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=quiz.id,
        kind="quiz",
        attempt=attempt,
        passed=not wrong,
        details={"answers": dict(answers), "wrong": wrong},
    )
    session.add(row)
    session.flush()
    touch(participant)
    if not wrong:
        advance(session, ctx)
    elif attempt + 1 >= quiz.max_attempts:
        set_participant_status(
            session,
            participant_id,
            ParticipantStatus.SCREENED_OUT,
            reason=f"failed the quiz {quiz.id!r} {attempt + 1} times",
            actor=actor_of(participant),
        )
    return _outcome(row, quiz, attempt, participant.status, duplicate=False)


def answer_key(session: Session, participant_id: int, phase_index: int) -> dict[str, int]:
    """The right answers of a quiz phase: what a synthetic participant who read the
    instructions gives (`study.simulate`); never sent to a browser."""
    participant = get_participant(session, participant_id)
    planned = context_of(session, participant).phase(phase_index)
    if planned is None or not isinstance(planned.phase, QuizPhase):
        raise WrongPhase(f"phase {phase_index} is not a quiz")
    return {q.id: q.correct for q in planned.phase.questions}


def _outcome(
    row: CheckResult, quiz: QuizPhase, attempt: int, status: ParticipantStatus, *, duplicate: bool
) -> QuizOutcome:
    return QuizOutcome(
        passed=row.passed,
        wrong=tuple(row.details.get("wrong", ())),
        attempts_left=max(0, quiz.max_attempts - attempt - 1),
        screened_out=status == ParticipantStatus.SCREENED_OUT,
        duplicate=duplicate,
    )


@dataclass(frozen=True)
class DeviceReport:
    """What the browser measured (window in CSS px, median round trip, canvas drawing)."""

    width: int
    height: int
    rtt_ms: float
    canvas_ok: bool
    input_device: str


def device_problems(spec: DeviceCheckSpec, report: DeviceReport) -> list[str]:
    """Each threshold the browser misses, in words a participant can act on."""
    problems = []
    if report.width < spec.min_width or report.height < spec.min_height:
        problems.append(
            f"The window is {report.width}×{report.height}; make it at least "
            f"{spec.min_width}×{spec.min_height} (maximise it or zoom out)."
        )
    if report.rtt_ms > spec.max_rtt_ms:
        problems.append(
            f"The connection to the study takes {report.rtt_ms:.0f} ms per round trip "
            f"(at most {spec.max_rtt_ms:.0f} ms); try a wired or faster network."
        )
    if spec.require_canvas and not report.canvas_ok:
        problems.append("This browser cannot draw the robot (canvas); try a current Chrome.")
    return problems


def record_device_check(
    session: Session, participant_id: int, report: DeviceReport
) -> tuple[bool, list[str]]:
    """Judge and store one device check (it belongs to the phase the participant is in)."""
    participant = get_participant(session, participant_id)
    require_active(participant)
    ctx = context_of(session, participant)
    planned = ctx.current
    if planned is None:
        raise WrongPhase("the protocol is finished")
    problems = device_problems(ctx.protocol.settings.device_check, report)
    n = session.scalar(
        select(CheckResult.attempt)
        .where(
            CheckResult.participant_id == participant_id,
            CheckResult.phase_index == planned.index,
        )
        .order_by(CheckResult.attempt.desc())
        .limit(1)
    )
    session.add(
        CheckResult(
            participant_id=participant_id,
            phase_index=planned.index,
            phase_id=planned.phase.id,
            kind="device",
            attempt=0 if n is None else n + 1,
            passed=not problems,
            details={
                "width": report.width,
                "height": report.height,
                "rtt_ms": report.rtt_ms,
                "canvas_ok": report.canvas_ok,
                "input_device": report.input_device,
                "problems": problems,
            },
        )
    )
    session.flush()
    return not problems, problems


def attention_items(protocol: Protocol) -> dict[tuple[str, str], int]:
    """(phase id, item id) → the expected answer, for every attention-check item."""
    out = {}
    for leaf, _ in protocol.leaves():
        if isinstance(leaf, QuestionnairePhase):
            for item in leaf.items:
                if isinstance(item, LikertItem) and item.attention_expected is not None:
                    out[(leaf.id, item.id)] = item.attention_expected
    return out


def attention_failures(session: Session, protocol: Protocol, participant_id: int) -> int:
    """How many attention items the participant answered other than asked."""
    expected = attention_items(protocol)
    if not expected:
        return 0
    answers = session.execute(
        select(
            QuestionnaireAnswer.phase_id, QuestionnaireAnswer.item_id, QuestionnaireAnswer.value
        ).where(QuestionnaireAnswer.participant_id == participant_id)
    ).all()
    return sum(
        1
        for phase_id, item_id, value in answers
        if (phase_id, item_id) in expected and value != expected[(phase_id, item_id)]
    )
