"""The `/ws/teleop` endpoint: handshake checks, then one `TeleopConnection` per socket."""

from __future__ import annotations

import logging
from urllib.parse import urlsplit

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from lfd_study.api.logging_setup import bind_participant
from lfd_study.api.services import services_of
from lfd_study.api.settings import ApiSettings
from lfd_study.api.ws.connection import TeleopConnection
from lfd_study.api.ws.hub import Hub
from lfd_study.api.ws.protocol import (
    SUBPROTOCOL,
    CloseCode,
    ProtocolError,
    encode_server_message,
)
from lfd_study.api.ws.records import TeleopStore
from lfd_study.study.errors import AppError

log = logging.getLogger(__name__)
router = APIRouter()


def origin_allowed(websocket: WebSocket, settings: ApiSettings) -> bool:
    """Same-origin (Origin's host equals Host) or listed in `LFD_ALLOWED_ORIGINS`.

    Browsers always send Origin on WebSocket handshakes; a missing header means a
    non-browser client, which cross-site attacks cannot use.
    """
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    if origin in settings.allowed_origins:
        return True
    host = websocket.headers.get("host")
    return host is not None and urlsplit(origin).netloc == host


async def _refuse(websocket: WebSocket, error: ProtocolError) -> None:
    await websocket.send_text(encode_server_message(error.to_message()))
    await websocket.close(int(error.code), error.error)


@router.websocket("/ws/teleop")
async def teleop_socket(websocket: WebSocket) -> None:
    app = websocket.app
    settings: ApiSettings = app.state.settings
    services = services_of(app)
    hub: Hub = services.hub
    store: TeleopStore = services.teleop_store
    offered = websocket.scope.get("subprotocols", [])
    await websocket.accept(subprotocol=SUBPROTOCOL if SUBPROTOCOL in offered else None)
    if SUBPROTOCOL not in offered:
        await _refuse(
            websocket,
            ProtocolError(CloseCode.VERSION, "version", f"offer subprotocol {SUBPROTOCOL}"),
        )
        return
    if not origin_allowed(websocket, settings):
        await _refuse(
            websocket,
            ProtocolError(CloseCode.FORBIDDEN_ORIGIN, "forbidden_origin", "origin not allowed"),
        )
        return
    token = websocket.cookies.get(settings.cookie_name)
    try:
        if not token:
            raise AppError("open your participant link first", 401)
        participant_id = await services.run_sync(services.participant_id_for_token, token)
    except AppError as exc:
        await _refuse(
            websocket, ProtocolError(CloseCode.UNAUTHENTICATED, "unauthenticated", exc.message)
        )
        return

    bind_participant(participant_id)  # this socket's log lines name its participant
    conn = TeleopConnection(
        websocket,
        participant_id,
        store,
        hub,
        run_sync=services.run_sync,
    )
    limit = settings.ws_max_message_bytes
    try:
        await conn.open()
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            text = message.get("text")
            if text is None:
                raise ProtocolError(
                    CloseCode.MALFORMED, "binary_not_accepted", "send JSON text frames"
                )
            if len(text) > limit:
                raise ProtocolError(
                    CloseCode.TOO_LARGE, "too_large", f"messages are limited to {limit} bytes"
                )
            await conn.handle_text(text)
    except ProtocolError as exc:
        await conn.shutdown(exc)
        return
    except WebSocketDisconnect:
        pass
    except Exception:
        log.exception("teleop socket failed")
        await conn.shutdown(ProtocolError(CloseCode.STUDY_ERROR, "internal", "server error"))
        return
    await conn.shutdown(None)
