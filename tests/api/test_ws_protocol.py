"""The Python half of the WebSocket protocol against the golden fixtures the TS tests share."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import get_args

import pytest
from pydantic import ValidationError

from lfd_study.api.scene import scene_spec
from lfd_study.api.ws.connection import PAUSED_MESSAGE
from lfd_study.api.ws.protocol import (
    AckMessage,
    CloseCode,
    CommandMessage,
    DriverMessage,
    EndMessage,
    EpisodeMessage,
    Frame,
    PongMessage,
    ProtocolError,
    ServerMessage,
    StatusMessage,
    decode_frame,
    encode_frame,
    encode_server_message,
    parse_client_message,
    server_message_adapter,
)
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import ObjectState, RobotState, SceneState

FIXTURES = Path(__file__).resolve().parents[2] / "frontend" / "protocol-fixtures" / "v1"


def _fixture_frame() -> Frame:
    d = json.loads((FIXTURES / "frame.json").read_text())
    return Frame(
        episode=d["episode"],
        t=d["t"],
        done=d["done"],
        success=d["success"],
        server_us=d["server_us"],
        u=tuple(d["u"]),
        arm=tuple(d["arm"]),
        bodies=tuple(tuple(b) for b in d["bodies"]),
    )


def test_frame_encoding_matches_golden_bytes() -> None:
    assert encode_frame(_fixture_frame()) == (FIXTURES / "frame.bin").read_bytes()


def test_frame_round_trips() -> None:
    data = (FIXTURES / "frame.bin").read_bytes()
    assert decode_frame(data) == _fixture_frame()
    with pytest.raises(ValueError, match="length"):
        decode_frame(data[:-1])


CLIENT = json.loads((FIXTURES / "client_messages.json").read_text())


@pytest.mark.parametrize("case", CLIENT["valid"], ids=lambda c: c["name"])
def test_valid_client_messages_parse(case: dict[str, object]) -> None:
    msg = parse_client_message(json.dumps(case["message"]))
    assert msg.model_dump(mode="json") == case["message"]


def test_command_fields() -> None:
    msg = parse_client_message(json.dumps(CLIENT["valid"][1]["message"]))
    assert isinstance(msg, CommandMessage)
    assert msg.u == (0.5, -1.0)
    assert (msg.trajectory_id, msg.t, msg.episode) == (3, 5, 7)


@pytest.mark.parametrize("case", CLIENT["invalid"], ids=lambda c: c["name"])
def test_invalid_client_messages_get_their_code(case: dict[str, object]) -> None:
    with pytest.raises(ProtocolError) as info:
        parse_client_message(str(case["text"]))
    assert int(info.value.code) == case["code"]
    assert info.value.error == case["error"]
    assert 4000 <= int(info.value.code) <= 4999
    assert info.value.message


def test_binary_client_frames_are_refused() -> None:
    with pytest.raises(ProtocolError) as info:
        parse_client_message(b"\x00\x01")
    assert info.value.error == "binary_not_accepted"


SERVER = json.loads((FIXTURES / "server_messages.json").read_text())
SERVER_BY_OP = {m["op"]: m for m in SERVER["valid"]}


def _scene_state() -> SceneState:
    return SceneState(
        step=0,
        robot=RobotState(0.0, 25.0, (60.0, 25.0)),
        objects=(ObjectState(((0.0, 0.0), (4.0, 0.0), (0.0, 4.0)), (60.0, 55.0), 0.25),),
    )


def _server_messages() -> dict[str, ServerMessage]:
    """Each server message as the server builds it (the scene from the real `scene_spec`)."""
    return {
        "episode": EpisodeMessage(
            episode=7,
            trajectory_id=3,
            t=0,
            attempt=0,
            task="hc_demos",
            rate_hz=10.0,
            horizon=40,
            acked_t=-1,
            scene=scene_spec(WorldConfig(), _scene_state()),
        ),
        "ack": AckMessage(trajectory_id=3, t=12),
        "end": EndMessage(trajectory_id=3, t=40, success=True, can_redo=False),
        "pong": PongMessage(id=9),
        "status": StatusMessage(status="paused", message=PAUSED_MESSAGE),
        "driver": DriverMessage(driver="human", t=6),
        "error": ProtocolError(
            CloseCode.OUT_OF_ORDER, "out_of_order", "expected step 5, got 6"
        ).to_message(),
    }


def test_the_fixtures_hold_one_of_every_server_message() -> None:
    ops = {get_args(m.model_fields["op"].annotation)[0] for m in get_args(ServerMessage)}
    assert set(SERVER_BY_OP) == ops == set(_server_messages())
    assert len(SERVER["valid"]) == len(ops)


@pytest.mark.parametrize("op", sorted(SERVER_BY_OP))
def test_server_messages_encode_to_their_golden_text(op: str) -> None:
    """Byte for byte, key order included: the TS tests parse exactly these fixtures."""
    golden = json.dumps(SERVER_BY_OP[op], separators=(",", ":"))
    assert encode_server_message(_server_messages()[op]) == golden


@pytest.mark.parametrize("text", SERVER["invalid"])
def test_what_the_browser_refuses_the_server_models_refuse(text: str) -> None:
    with pytest.raises(ValidationError):
        server_message_adapter.validate_json(text)


def test_a_non_finite_number_cannot_become_a_server_message() -> None:
    fields = {k: v for k, v in _server_messages()["episode"] if k != "rate_hz"}
    with pytest.raises(ValidationError):
        EpisodeMessage(**fields, rate_hz=math.nan)
