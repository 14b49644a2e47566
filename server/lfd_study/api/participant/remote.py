"""Routes of studies run online: the self-enrolling link, checks, withdrawal, the log.

``GET /r/{token}`` is the link a panel posts. It answers a redirect to the app with the
participant's cookie, or one short page saying why not (closed, full, a missing panel id);
it never names, counts or lists other participants, and a wrong token gets the same 404 as
any unknown path. Visits are rate-limited per client address in memory (addresses are
personal data and are never stored).
"""

from __future__ import annotations

import html
import threading
import time
from collections import deque
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import ValidationError

from lfd_study.api.deps import CurrentParticipant, ServicesDep, SessionDep, SettingsDep
from lfd_study.api.errors import ErrorBody
from lfd_study.api.participant import service
from lfd_study.api.participant.remote_schemas import (
    DeviceCheckIn,
    DeviceCheckResultOut,
    InteractionAck,
    InteractionBatchIn,
    QuizIn,
    QuizOut,
    WithdrawIn,
    WithdrawOut,
)
from lfd_study.api.settings import ApiSettings
from lfd_study.study import checks, completion, interactions, recruitment
from lfd_study.study.enrolment import participant_for_token
from lfd_study.study.errors import AppError, InvalidInput, NotFound

ERRORS: dict[int | str, dict[str, object]] = {
    code: {"model": ErrorBody} for code in (401, 403, 404, 409, 422, 429)
}
router = APIRouter(prefix="/api/participant", tags=["participant"], responses=ERRORS)
link_router = APIRouter(tags=["participant"])


class TooManyVisits(AppError):  # noqa: N818
    status_code = 429
    code = "rate_limited"


class VisitLimiter:
    """Visits per client address in a sliding minute."""

    def __init__(self, per_minute: int) -> None:
        self.per_minute = per_minute
        self._visits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def allow(self, key: str) -> bool:
        with self._lock:
            now = time.monotonic()
            q = self._visits.setdefault(key, deque())
            while q and now - q[0] > 60.0:
                q.popleft()
            if len(q) >= self.per_minute:
                return False
            q.append(now)
            if len(self._visits) > 10_000:  # bound memory under a spray of addresses
                for k in [k for k, v in self._visits.items() if not v]:
                    del self._visits[k]
            return True


def _limiter(request: Request, settings: ApiSettings) -> VisitLimiter:
    state = request.app.state
    limiter: VisitLimiter | None = getattr(state, "recruitment_limiter", None)
    if limiter is None:
        limiter = VisitLimiter(settings.recruitment_visits_per_minute)
        state.recruitment_limiter = limiter
    return limiter


#: Plain pages: the CSP allows no inline style, and a browser's defaults print well.
_PAGE = """<!doctype html><html lang="en"><meta charset="utf-8">
<meta name="viewport" content="width=device-width,initial-scale=1"><title>Study link</title>
<main>
<h1>Study link</h1><p id="link-problem">{message}</p></main></html>"""


_START = """<!doctype html><html lang="en"><meta charset="utf-8">
<meta name="viewport" content="width=device-width,initial-scale=1"><title>Start the study</title>
<main><h1>Start the study</h1>
<p>This link enrols you as a new participant.</p>
<form method="post"><button type="submit" id="start">Start the study</button></form>
</main></html>"""


def _link_visit(
    token: str, request: Request, session: SessionDep, settings: ApiSettings, *, start: bool
) -> Response:
    client = request.client.host if request.client else "unknown"
    if not _limiter(request, settings).allow(client):
        raise TooManyVisits("too many visits from this address; wait a minute and try again")
    current = None
    cookie = request.cookies.get(settings.cookie_name)
    if cookie:
        try:
            current = participant_for_token(session, cookie)
        except NotFound:
            current = None
    headers = {"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"}
    try:
        if not start and recruitment.needs_start(session, token, current):
            return HTMLResponse(_START, headers=headers)
        visit = recruitment.visit(
            session, token, dict(request.query_params), current_participant=current
        )
    except NotFound:
        raise
    except AppError as exc:
        page = _PAGE.format(message=html.escape(exc.message))
        return HTMLResponse(page, status_code=exc.status_code, headers=headers)
    response = RedirectResponse("/app/", status_code=303, headers=headers)
    response.set_cookie(
        settings.cookie_name,
        visit.token,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path="/",
        max_age=60 * 60 * 24 * 14,
    )
    return response


LINK_RESPONSES: dict[int | str, dict[str, object]] = {
    200: {"description": "an anonymous link's Start page", "content": {"text/html": {}}},
    404: {"model": ErrorBody},
    410: {"description": "closed or full"},
}


@link_router.get(
    "/r/{token}",
    operation_id="openStudyLink",
    response_class=RedirectResponse,
    status_code=303,
    responses=LINK_RESPONSES,
)
def open_study_link(
    token: str, request: Request, session: SessionDep, settings: SettingsDep
) -> Response:
    """Enrol through the study's shareable link (or resume, with the same panel id); an
    anonymous link first shows a Start button, so previews and prefetches enrol nobody."""
    return _link_visit(token, request, session, settings, start=False)


@link_router.post(
    "/r/{token}",
    operation_id="startStudyLink",
    response_class=RedirectResponse,
    status_code=303,
    responses=LINK_RESPONSES,
)
def start_study_link(
    token: str, request: Request, session: SessionDep, settings: SettingsDep
) -> Response:
    """The Start button of an anonymous link: enrol a new participant."""
    return _link_visit(token, request, session, settings, start=True)


@router.post("/quiz", operation_id="answerQuiz")
def answer_quiz(
    body: QuizIn, participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> QuizOut:
    """One attempt at the comprehension quiz; wrong answers are named, the last fail screens out."""
    outcome = checks.answer_quiz(
        session, participant.id, body.phase_index, body.attempt, body.answers
    )
    return QuizOut(
        passed=outcome.passed,
        wrong=list(outcome.wrong),
        attempts_left=outcome.attempts_left,
        screened_out=outcome.screened_out,
        state=service.state(services, session, participant),
    )


@router.post("/device-check", operation_id="reportDeviceCheck")
def device_check(
    body: DeviceCheckIn, participant: CurrentParticipant, session: SessionDep
) -> DeviceCheckResultOut:
    """Judge the browser's measurements against the protocol's thresholds (stored)."""
    passed, problems = checks.record_device_check(
        session,
        participant.id,
        checks.DeviceReport(
            width=body.width,
            height=body.height,
            rtt_ms=body.rtt_ms,
            canvas_ok=body.canvas_ok,
            input_device=body.input_device,
        ),
    )
    return DeviceCheckResultOut(passed=passed, problems=problems)


@router.post("/withdraw", operation_id="withdrawSelf")
def withdraw(
    body: WithdrawIn, participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> WithdrawOut:
    """End the participation now; keep or delete what was recorded (audited)."""
    if body.confirm_code != participant.code:
        raise InvalidInput(f"type your participant code ({participant.code}) to confirm")
    result = completion.withdraw_self(
        session, participant.id, delete_data=body.delete_data, reason=body.reason
    )
    return WithdrawOut(
        deleted=result.deleted is not None,
        deletion_pending=result.deletion_pending,
        state=service.state(services, session, participant),
    )


def _store_batch(
    session: SessionDep, participant_id: int, batch: InteractionBatchIn
) -> InteractionAck:
    stored = interactions.record_events(
        session,
        participant_id,
        batch.client_id,
        [
            interactions.EventIn(e.seq, e.event, e.phase_index, e.trajectory_id, e.t)
            for e in batch.events
        ],
    )
    return InteractionAck(stored=stored)


@router.post("/interactions", operation_id="logInteractions")
def log_interactions(
    body: InteractionBatchIn, participant: CurrentParticipant, session: SessionDep
) -> InteractionAck:
    """A batch of the interaction log (a resent event is stored once)."""
    return _store_batch(session, participant.id, body)


async def _raw_body(request: Request) -> bytes:
    return await request.body()


@router.post("/interactions/beacon", include_in_schema=False)
def log_interactions_beacon(
    raw: Annotated[bytes, Depends(_raw_body)],
    participant: CurrentParticipant,
    session: SessionDep,
) -> InteractionAck:
    """The same batch as `text/plain`: what `navigator.sendBeacon` sends on pagehide."""
    try:
        batch = InteractionBatchIn.model_validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InvalidInput(f"interaction log: {where}: {first['msg']}") from None
    return _store_batch(session, participant.id, batch)


_COPY = """<!doctype html><html lang="en"><meta charset="utf-8">
<meta name="viewport" content="width=device-width,initial-scale=1">
<title>Your consent — {title}</title>
<main>
<h1>{title}</h1>{body}
<p>Keep this page for your records; print it or save it as a PDF.</p></main></html>"""


@router.get("/consent-copy", operation_id="getConsentCopy", response_class=HTMLResponse)
def consent_copy(participant: CurrentParticipant, session: SessionDep) -> HTMLResponse:
    """A printable page of the consent the participant agreed to (version, date, code)."""
    copies = completion.consent_copies(session, participant.id)
    if not copies:
        raise NotFound("no consent has been given yet")
    parts = []
    for c in copies:
        text = "".join(f"<p>{html.escape(p)}</p>" for p in c.text.split("\n\n") if p.strip())
        parts.append(
            f"<section><p><strong>Participant {html.escape(c.participant_code)}</strong> · "
            f"consent version {html.escape(c.version)} · agreed {html.escape(c.given_at)}</p>"
            f"{text}<p><small>SHA-256 of the text: "
            f"{c.text_sha256}</small></p></section>"
        )
    page = _COPY.format(title=html.escape(copies[0].study_title), body="".join(parts))
    return HTMLResponse(page, headers={"Cache-Control": "no-store"})
