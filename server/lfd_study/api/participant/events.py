"""`GET /api/participant/events`: the experimenter's pause, resume and withdrawal, pushed.

Pages without a teleop socket (labelling, questionnaires, watching, waiting) open this
server-sent event stream; each event's data is the socket's own `StatusMessage`, so both
transports say the same thing in the same words. The first event is the current status,
then one per change (the server's `LiveWatch` reads every quarter second). A stream ends
after `STREAM_S` and at shutdown, and the browser's EventSource reopens it by itself (after
the `retry` the stream names), so no stream outlives a restart by long.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from lfd_study.api.errors import ErrorBody
from lfd_study.api.services import services_of
from lfd_study.api.settings import ApiSettings
from lfd_study.api.ws.protocol import StatusMessage, encode_server_message
from lfd_study.study.errors import AppError, NotAuthenticated
from lfd_study.study.sessions import LiveState

router = APIRouter(prefix="/api/participant", tags=["participant"])

STREAM_S = 20.0
RETRY_MS = 500

WORDS = {
    "active": "The study goes on.",
    "paused": "The experimenter has paused the study. Please wait; it will go on from here.",
    "withdrawn": "Your participation has ended. Thank you.",
}


def status_message(state: LiveState) -> StatusMessage:
    status = state.status if state.status in ("active", "paused") else "withdrawn"
    return StatusMessage(status=status, message=WORDS[status])


@router.get(
    "/events",
    operation_id="participantEvents",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "StatusMessage events"},
        401: {"model": ErrorBody},
    },
)
async def participant_events(request: Request) -> StreamingResponse:
    """The participant's status as server-sent events (`StatusMessage` JSON per event)."""
    settings: ApiSettings = request.app.state.settings
    services = services_of(request.app)
    token = request.cookies.get(settings.cookie_name)
    if not token:
        raise NotAuthenticated("open your participant link to continue", 401)
    try:
        participant_id = await services.run_sync(services.participant_id_for_token, token)
    except AppError:
        raise NotAuthenticated("this participant link is not valid; open it again", 401) from None
    watch = services.watch
    queue = watch.subscribe(participant_id)

    async def stream() -> AsyncIterator[str]:
        last: str | None = None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + STREAM_S
        try:
            yield f"retry: {RETRY_MS}\n\n"
            while True:
                left = deadline - loop.time()
                if left <= 0:
                    return
                try:
                    state = await asyncio.wait_for(queue.get(), left)
                except TimeoutError:
                    return
                if state is None:
                    return
                data = encode_server_message(status_message(state))
                if data != last:
                    last = data
                    yield f"event: status\ndata: {data}\n\n"
        finally:
            watch.unsubscribe(participant_id, queue)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )
