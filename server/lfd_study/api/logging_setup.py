"""Logging configured once, by the process entry point; participant tokens never logged.

Two formats (``LFD_LOG_FORMAT``): ``text`` lines for a person, ``json`` (one object a line)
for a log collector. Either way each record carries the ids of what it happened in: the
HTTP request or WebSocket (``request_id``, from a sane incoming ``X-Request-ID`` or made
here, and sent back in the response's ``X-Request-ID``) and, on the teleop socket, the
pseudonymous participant id (``participant``) — so one session's lines can be followed
through a study day. The ids live in context variables: the tasks a socket starts inherit
them.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import secrets
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

_TOKEN_PATH = re.compile(r"/p/[^/?\s\"]+")
#: A study link's path and query: the query carries panel ids (personal data).
_STUDY_LINK = re.compile(r"/r/[^\s\"]+")
_SANE_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")

request_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "lfd_request_id", default=None
)
participant_var: contextvars.ContextVar[int | None] = contextvars.ContextVar(
    "lfd_participant", default=None
)


def redact(text: str) -> str:
    """Hide the secret part of participant links (`/p/<token>` → `/p/…`) and a study link
    with its panel ids (`/r/<token>?PROLIFIC_PID=…` → `/r/…`)."""
    return _STUDY_LINK.sub("/r/…", _TOKEN_PATH.sub("/p/…", text))


class RedactTokens(logging.Filter):
    """Strip participant tokens from any record (uvicorn's access log included)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(
                redact(a) if isinstance(a, str) else a
                for a in (record.args if isinstance(record.args, tuple) else (record.args,))
            )
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


class ContextIds(logging.Filter):
    """Put the current request's and participant's ids on every record."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.request_id = request_id_var.get()
        record.participant = participant_var.get()
        return True


class JsonFormatter(logging.Formatter):
    """One JSON object a line: time, level, logger, message, ids, exception."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": redact(record.getMessage()),
        }
        for key in ("request_id", "participant"):
            value = getattr(record, key, None)
            if value is not None:
                entry[key] = value
        if record.exc_info:
            entry["exception"] = redact(self.formatException(record.exc_info))
        return json.dumps(entry, ensure_ascii=False)


def bind_participant(participant_id: int) -> None:
    """From here on, this task's (and its children's) log lines name the participant."""
    participant_var.set(participant_id)


class RequestIds:
    """ASGI middleware: one request id per HTTP request or WebSocket, in logs and headers."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        incoming = dict(scope.get("headers") or []).get(b"x-request-id", b"").decode("latin-1")
        rid = incoming if _SANE_REQUEST_ID.match(incoming) else secrets.token_hex(8)
        token = request_id_var.set(rid)
        if scope["type"] == "websocket":
            # Only an HTTP response carries the header: a socket's messages go straight
            # through, not through one more wrapper per frame (30 frames a second each).
            try:
                await self.app(scope, receive, send)
            finally:
                request_id_var.reset(token)
            return

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", rid.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            request_id_var.reset(token)


def configure_logging(level: str = "info", fmt: str = "text") -> None:
    handler = logging.StreamHandler()
    if fmt == "json":
        handler.setFormatter(JsonFormatter())
    else:
        handler.setFormatter(
            logging.Formatter(
                "%(asctime)s %(levelname)s %(name)s [%(request_id)s %(participant)s]: %(message)s"
            )
        )
    logging.basicConfig(level=level.upper(), handlers=[handler])
    token_filter = RedactTokens()
    for name in ("uvicorn", "uvicorn.access", "uvicorn.error", "lfd_study"):
        logging.getLogger(name).addFilter(token_filter)
    for h in logging.getLogger().handlers:
        h.addFilter(token_filter)
        h.addFilter(ContextIds())
