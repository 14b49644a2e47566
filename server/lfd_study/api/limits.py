"""Bounds on request bodies, derived from the schemas they carry.

Most participant requests are a few hundred bytes, so the default bound is small. Two
routes carry text whose length a person or a protocol chooses, and their bound follows from
their schema rather than a guess: a body that the schema accepts must never be refused
as too large (two long questionnaire answers within their own limits once were), and a
body the schema would refuse anyway need not be read past that size.

The worst case per character is six bytes: a browser's ``JSON.stringify`` writes a
control character as a ``\\uXXXX`` escape, and no character takes more.

The whole body is read (up to the bound) before the app sees it, so a chunked body over
the bound gets the same 413 as one that declares its length, instead of the 400 that
FastAPI's body parser would answer when reading fails half-way.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: Bytes one character of a JSON string may take on the wire.
JSON_BYTES_PER_CHAR = 6
#: Room for a body's keys, numbers and punctuation around its text.
ENVELOPE_BYTES = 16 * 1024

MAX_BODY_BYTES = 64 * 1024

#: A questionnaire submission: at most this many answers...
MAX_ANSWERS = 200
#: ...each with an item id of at most this many characters...
MAX_ITEM_ID_CHARS = 100
#: ...and a free text of at most a protocol item's largest ``max_length``...
MAX_ANSWER_TEXT_CHARS = 20_000
#: ...and all texts of one submission together at most this many characters.
MAX_ANSWERS_TOTAL_TEXT_CHARS = 200_000
#: An uploaded protocol's YAML text.
MAX_PROTOCOL_TEXT_CHARS = 256_000

QUESTIONNAIRE_MAX_BODY_BYTES = (
    (MAX_ANSWERS_TOTAL_TEXT_CHARS + MAX_ANSWERS * MAX_ITEM_ID_CHARS) * JSON_BYTES_PER_CHAR
    + MAX_ANSWERS * 64
    + ENVELOPE_BYTES
)
PROTOCOL_UPLOAD_MAX_BODY_BYTES = MAX_PROTOCOL_TEXT_CHARS * JSON_BYTES_PER_CHAR + ENVELOPE_BYTES

ROUTE_LIMITS: dict[str, int] = {
    "/api/participant/questionnaire": QUESTIONNAIRE_MAX_BODY_BYTES,
    "/api/admin/studies": PROTOCOL_UPLOAD_MAX_BODY_BYTES,
}


def limit_for(path: str) -> int:
    return ROUTE_LIMITS.get(path.rstrip("/") or "/", MAX_BODY_BYTES)


class BodyLimit:
    """Refuse bodies over their route's bound with 413, declared length or chunked alike."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = limit_for(scope.get("path", ""))
        for name, value in scope.get("headers", []):
            if name == b"content-length" and value.isdigit() and int(value) > limit:
                await _too_large(send, limit)
                return
        body = bytearray()
        while True:
            message = await receive()
            if message["type"] != "http.request":
                # The client went away before the body was complete: nothing to answer.
                return
            body += message.get("body", b"")
            if len(body) > limit:
                await _too_large(send, limit)
                return
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay_then_receive() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()

        await self.app(scope, replay_then_receive, send)


async def _too_large(send: Send, limit: int) -> None:
    body = (
        b'{"detail":"request bodies here are limited to ' + str(limit).encode() + b' bytes",'
        b'"error":"TooLarge"}'
    )
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
