"""The Python half of the WebSocket protocol against the golden fixtures the TS tests share."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lfd_study.api.ws.protocol import (
    CommandMessage,
    Frame,
    ProtocolError,
    decode_frame,
    encode_frame,
    parse_client_message,
)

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


def test_episode_fixture_scene_is_what_the_server_sends() -> None:
    """The TS tests parse this fixture; it must be the shape `scene_spec` really produces."""
    from lfd_study.api.scene import scene_spec
    from lfd_study.sim.config import WorldConfig
    from lfd_study.sim.state import ObjectState, RobotState, SceneState

    state = SceneState(
        step=0,
        robot=RobotState(0.0, 25.0, (60.0, 25.0)),
        objects=(ObjectState(((0.0, 0.0), (4.0, 0.0), (0.0, 4.0)), (60.0, 55.0), 0.25),),
    )
    episode = next(m for m in SERVER["valid"] if m["op"] == "episode")
    assert scene_spec(WorldConfig(), state).model_dump(mode="json") == episode["scene"]
