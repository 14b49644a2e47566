"""The teleoperation WebSocket protocol, version 1 (mirrored in `frontend/src/protocol/`).

Shaped like foxglove's ws-protocol: control messages are JSON objects tagged by `op`, the
per-step data message is binary with a fixed little-endian header, and one set of golden
fixtures (`frontend/protocol-fixtures/`) is checked by both the Python and TypeScript tests.
The episode's shapes travel once (JSON `episode`); each step then costs a few dozen bytes.

Binary frame (all little-endian)::

    offset size  field
    0      u8    kind        (1 = frame)
    1      u8    version     (PROTOCOL_VERSION)
    2      u16   n_bodies
    4      u32   episode     (connection-local serial announced by `episode`)
    8      u32   t           (step index of the state shown)
    12     u32   flags       (bit 0 done, bit 1 success, bit 2 the participant drove the
                                step that led to t: intervention rollouts)
    16     u32   server_us   (command received -> frame encoded, microseconds)
    20     f32   u_rotation  (normalised control executed to reach t)
    24     f32   u_extension
    28     f32×4 arm: rotation (rad), extension (cm), gripper x, gripper y (cm)
    44     f32×3 per body: x (cm), y (cm), angle (rad)

Every client message is validated field by field; a violation is answered by an `error`
message and the socket is closed with the matching 4000–4999 code. Server messages are
models too (`ServerMessage`), encoded only by `encode_server_message`, so what the browser
parses is exactly what the fixtures pin.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from lfd_study.api.participant.schemas import SceneSpecOut

PROTOCOL_VERSION = 1
SUBPROTOCOL = "lfd.teleop.v1"
FRAME_KIND = 1
MAX_MESSAGE_BYTES = 4096

FLAG_DONE = 1
FLAG_SUCCESS = 2
FLAG_HUMAN = 4

_HEADER = struct.Struct("<BBHIIIIff")
_ARM = struct.Struct("<ffff")
_BODY = struct.Struct("<fff")
HEADER_BYTES = _HEADER.size + _ARM.size


class CloseCode(IntEnum):
    """Application close codes (RFC 6455 reserves 4000–4999 for applications)."""

    MALFORMED = 4000
    INVALID = 4001
    UNKNOWN_OP = 4002
    OUT_OF_ORDER = 4003
    TOO_LARGE = 4004
    UNAUTHENTICATED = 4005
    FORBIDDEN_ORIGIN = 4006
    NO_TELEOP_TASK = 4007
    WRONG_EPISODE = 4008
    SUPERSEDED = 4009
    STUDY_ERROR = 4010
    VERSION = 4011
    #: The participant was withdrawn (or finished): the page shows where they are now.
    ENDED = 4012
    # The page answers SUPERSEDED with "Take it back here" and every other code by asking
    # the server where the participant is (a demonstration resumes, held): none is final.


class ProtocolError(Exception):
    """A client message broke the protocol; sent as `error` then the socket closes."""

    def __init__(self, code: CloseCode, error: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.error = error
        self.message = message

    def to_message(self) -> ErrorMessage:
        return ErrorMessage(code=int(self.code), error=self.error, message=self.message)


# ---------------------------------------------------------------------------- client → server

#: Defaults count as required in the schema the TypeScript types come from: the browser
#: always sends every field (the server still accepts them missing).
_Strict = ConfigDict(
    extra="forbid",
    strict=True,
    allow_inf_nan=False,
    json_schema_serialization_defaults_required=True,
)
Unit = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Small = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]


class InputMapping(BaseModel):
    """Which physical control drives each degree of freedom (stored with the trajectory)."""

    model_config = _Strict
    rotation: str = Field(max_length=40)
    extension: str = Field(max_length=40)
    invert_rotation: bool = False
    invert_extension: bool = False
    dead_zone: float = Field(ge=0.0, le=0.9, allow_inf_nan=False)


class InputDevice(BaseModel):
    model_config = _Strict
    device: Literal["gamepad", "keyboard"]
    id: str = Field(max_length=200)
    mapping: InputMapping


class StartMessage(BaseModel):
    """Start the current teleoperation task's episode, or resume the one in progress."""

    model_config = _Strict
    op: Literal["start"]
    v: Literal[1]
    input: InputDevice


Millis = Annotated[float, Field(ge=0.0, le=1e13, allow_inf_nan=False)]


class CommandMessage(BaseModel):
    """The command held during step `t` of episode `episode` (natural key: trajectory, t).

    Timing, all from the browser's clock (`performance.now()`, ms) and null when unknown:
    `client_ms` when the command was sent, `frame_t` the frame it was chosen on, `rtt_ms`
    the round trip that delivered that frame (command `frame_t − 1` sent → frame received,
    matched by its echoed `t`) and `shown_ms` when that frame was displayed. The server
    stores them with the step (latency as a covariate, `db.models.Step`).
    """

    model_config = _Strict
    op: Literal["command"]
    episode: int = Field(ge=0, le=2**32 - 1)
    trajectory_id: int = Field(ge=0, le=2**53)
    t: int = Field(ge=0, le=100_000)
    u: tuple[Unit, Unit]
    raw: list[Small] = Field(default_factory=list, max_length=16)
    client_ms: Millis | None = None
    frame_t: int | None = Field(default=None, ge=0, le=100_000)
    rtt_ms: Millis | None = None
    shown_ms: Millis | None = None


class TakeoverMessage(BaseModel):
    """Intervention rollouts: the participant holds the button — they drive from step `t`.

    A request, not a fact: the server decides who drives each step (its `driver` answer
    names the first step the participant drives) and never carries it over a reconnect.
    """

    model_config = _Strict
    op: Literal["takeover"]
    episode: int = Field(ge=0, le=2**32 - 1)
    t: int = Field(ge=0, le=100_000)


class HandbackMessage(BaseModel):
    """Intervention rollouts: the button is released — the robot drives again."""

    model_config = _Strict
    op: Literal["handback"]
    episode: int = Field(ge=0, le=2**32 - 1)
    t: int = Field(ge=0, le=100_000)


class PingMessage(BaseModel):
    model_config = _Strict
    op: Literal["ping"]
    id: int = Field(ge=0, le=2**53)


AnyClientMessage = StartMessage | CommandMessage | PingMessage | TakeoverMessage | HandbackMessage
ClientMessage = Annotated[AnyClientMessage, Field(discriminator="op")]
_client_adapter: TypeAdapter[AnyClientMessage] = TypeAdapter(ClientMessage)
_KNOWN_OPS = frozenset({"start", "command", "ping", "takeover", "handback"})


def parse_client_message(text: str | bytes) -> AnyClientMessage:
    """Validate one client message, raising `ProtocolError` with the close code to use."""
    if isinstance(text, bytes):
        raise ProtocolError(CloseCode.MALFORMED, "binary_not_accepted", "send JSON text frames")
    if len(text.encode("utf-8")) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            CloseCode.TOO_LARGE, "too_large", f"messages are limited to {MAX_MESSAGE_BYTES} bytes"
        )
    try:
        # NaN/Infinity literals are not JSON; refuse them at the parser already.
        data = json.loads(text, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(CloseCode.MALFORMED, "malformed_json", f"not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ProtocolError(CloseCode.MALFORMED, "not_an_object", "a message is a JSON object")
    op = data.get("op")
    if not isinstance(op, str) or op not in _KNOWN_OPS:
        raise ProtocolError(CloseCode.UNKNOWN_OP, "unknown_op", f"unknown op {op!r}"[:200])
    try:
        return _client_adapter.validate_json(text)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"][1:]) or "message"
        raise ProtocolError(
            CloseCode.INVALID, "invalid_field", f"{where}: {first['msg']}"[:300]
        ) from None


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not allowed")


# ---------------------------------------------------------------------------- server → client

#: Strict both ways: the server cannot build a message the browser's parser would refuse.
_Outgoing = ConfigDict(
    extra="forbid",
    strict=True,
    allow_inf_nan=False,
    frozen=True,
    json_schema_serialization_defaults_required=True,
)
Step = Annotated[int, Field(ge=0, le=100_000)]
Id = Annotated[int, Field(ge=0, le=2**53)]


class EpisodeMessage(BaseModel):
    """The episode this socket runs, sent in answer to every `start` (a resume too).

    The scene's static shapes travel here once; `t` is the step the next command is for and
    `acked_t` the highest step already committed (-1: none).
    """

    model_config = _Outgoing
    op: Literal["episode"] = "episode"
    v: Literal[1] = 1
    episode: int = Field(ge=0, le=2**32 - 1)
    trajectory_id: Id
    t: Step
    attempt: int = Field(ge=0)
    task: str
    rate_hz: float = Field(gt=0.0)
    horizon: Step
    acked_t: int = Field(ge=-1, le=100_000)
    scene: SceneSpecOut


class AckMessage(BaseModel):
    """Steps up to `t` of the trajectory are durable (sent after their commit, never before)."""

    model_config = _Outgoing
    op: Literal["ack"] = "ack"
    trajectory_id: Id
    t: Step


class EndMessage(BaseModel):
    """The episode is over; `can_redo` says whether the participant may choose to redo it."""

    model_config = _Outgoing
    op: Literal["end"] = "end"
    trajectory_id: Id
    t: Step
    success: bool
    can_redo: bool


class PongMessage(BaseModel):
    model_config = _Outgoing
    op: Literal["pong"] = "pong"
    id: Id


class StatusMessage(BaseModel):
    """The experimenter paused or resumed the participant, pushed as it happens.

    While ``paused`` the server executes no command (the page stops sending them); after
    ``active`` the page starts the episode again, which resumes at the last stored step.
    The same message is the data of the participant's server-sent events
    (``/api/participant/events``), so pages without a socket hear it too.
    """

    model_config = _Outgoing
    op: Literal["status"] = "status"
    status: Literal["active", "paused", "withdrawn"]
    message: str


class DriverMessage(BaseModel):
    """Who drives from step `t` on (intervention rollouts): the server's decision, sent in
    answer to `takeover` / `handback` and after `episode` (a new or resumed episode always
    starts with the robot driving: a reconnect never replays a take-over)."""

    model_config = _Outgoing
    op: Literal["driver"] = "driver"
    driver: Literal["human", "robot"]
    t: Step


class ErrorMessage(BaseModel):
    """Why the socket is about to close; `code` is the close code that follows."""

    model_config = _Outgoing
    op: Literal["error"] = "error"
    code: int = Field(ge=4000, le=4999)
    error: str
    message: str


ServerMessage = (
    EpisodeMessage
    | AckMessage
    | EndMessage
    | PongMessage
    | StatusMessage
    | DriverMessage
    | ErrorMessage
)
#: Every message model of the protocol, both ways: their schemas join the OpenAPI document
#: (`lfd_study.api.openapi`) so that the TypeScript types are generated, not copied.
MESSAGE_MODELS: tuple[type[BaseModel], ...] = (
    StartMessage,
    CommandMessage,
    PingMessage,
    TakeoverMessage,
    HandbackMessage,
    EpisodeMessage,
    AckMessage,
    EndMessage,
    PongMessage,
    StatusMessage,
    DriverMessage,
    ErrorMessage,
)
#: Parses server messages as the browser does (the tests check the fixtures with it).
server_message_adapter: TypeAdapter[ServerMessage] = TypeAdapter(
    Annotated[ServerMessage, Field(discriminator="op")]
)


def encode_server_message(message: ServerMessage) -> str:
    """The one encoder of JSON control messages: compact, no NaN (the models refuse it)."""
    return message.model_dump_json()


@dataclass(frozen=True, slots=True)
class Frame:
    """One step's poses: what the canvas needs, nothing more."""

    episode: int
    t: int
    done: bool
    success: bool
    server_us: int
    u: tuple[float, float]
    arm: tuple[float, float, float, float]
    bodies: tuple[tuple[float, float, float], ...]
    #: The participant (not the robot) chose `u` (intervention rollouts).
    human: bool = False


def encode_frame(frame: Frame) -> bytes:
    flags = (
        (FLAG_DONE if frame.done else 0)
        | (FLAG_SUCCESS if frame.success else 0)
        | (FLAG_HUMAN if frame.human else 0)
    )
    parts = [
        _HEADER.pack(
            FRAME_KIND,
            PROTOCOL_VERSION,
            len(frame.bodies),
            frame.episode,
            frame.t,
            flags,
            min(frame.server_us, 2**32 - 1),
            frame.u[0],
            frame.u[1],
        ),
        _ARM.pack(*frame.arm),
    ]
    parts.extend(_BODY.pack(*b) for b in frame.bodies)
    return b"".join(parts)


def decode_frame(data: bytes) -> Frame:
    """Inverse of `encode_frame` (used by the benchmark and tests)."""
    if len(data) < HEADER_BYTES:
        raise ValueError("frame shorter than its header")
    kind, version, n, episode, t, flags, server_us, u0, u1 = _HEADER.unpack_from(data, 0)
    if kind != FRAME_KIND or version != PROTOCOL_VERSION:
        raise ValueError(f"unexpected frame kind/version {kind}/{version}")
    if len(data) != HEADER_BYTES + n * _BODY.size:
        raise ValueError("frame length does not match its body count")
    arm = _ARM.unpack_from(data, _HEADER.size)
    bodies = tuple(_BODY.unpack_from(data, HEADER_BYTES + i * _BODY.size) for i in range(n))
    return Frame(
        episode=episode,
        t=t,
        done=bool(flags & FLAG_DONE),
        success=bool(flags & FLAG_SUCCESS),
        server_us=server_us,
        u=(u0, u1),
        arm=(arm[0], arm[1], arm[2], arm[3]),
        bodies=tuple((b[0], b[1], b[2]) for b in bodies),
        human=bool(flags & FLAG_HUMAN),
    )
