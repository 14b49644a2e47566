"""Protocol files: the shipped ones validate; mistakes are reported with file and field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from tests.conftest import PROTOCOLS

from lfd_study.study.protocol import ProtocolError, load_protocol, parse_protocol


@pytest.mark.parametrize(
    "name",
    [
        "laskey2017_singulation.yaml",
        "laskey2017_consistency.yaml",
        "pilot.yaml",
        "online_pilot.yaml",
    ],
)
def test_shipped_protocols_validate(name: str) -> None:
    protocol, _ = load_protocol(PROTOCOLS / name)
    assert protocol.sha256() == load_protocol(PROTOCOLS / name)[0].sha256()


def test_paper_protocol_structure() -> None:
    protocol, _ = load_protocol(PROTOCOLS / "laskey2017_singulation.yaml")
    assert protocol.block_ids == ("hc_block", "rc_block")
    assert protocol.demos_per_condition() == {"hc": 60, "rc": 60}
    assert protocol.evaluation_points() == {"hc": (20, 40, 60), "rc": (20, 40, 60)}
    # θ_0 after the 20 shared demos, θ_1 after the first RC iteration, θ_2 at the end.
    assert protocol.training_checkpoints()["rc"] == (20, 40, 60)
    plan = protocol.plan(["rc_block", "hc_block"])
    kinds = [p.phase.kind for p in plan]
    assert kinds == [
        "consent", "instructions", "watch_robot", "practice_rc", "practice_hc", "hc_demos",
        "rc_iterations", "questionnaire", "hc_demos", "questionnaire", "questionnaire",
        "train_evaluate",
    ]  # fmt: skip
    assert plan[5].conditions == ("hc", "rc")  # the initial 20 feed both learners
    assert plan[6].conditions == ("rc",)
    assert plan[8].conditions == ("hc",)
    tlx = plan[7].phase
    assert [i.id for i in tlx.scale_items()][:2] == ["tlx_mental", "tlx_physical"]  # type: ignore[union-attr]


def _paper_dict() -> dict:  # type: ignore[type-arg]
    return yaml.safe_load((PROTOCOLS / "laskey2017_singulation.yaml").read_text())


def test_error_names_file_field_and_problem(tmp_path: Path) -> None:
    data = _paper_dict()
    data["phases"][5]["n"] = 0
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    message = str(info.value)
    assert str(path) in message
    assert "phases[5].hc_demos.n" in message
    assert "greater than or equal to 1" in message


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda d: d["settings"].update(control_hz=-1), "settings.control_hz"),
        (lambda d: d["settings"].update(horizon="long"), "settings.horizon"),
        (lambda d: d["phases"].append({"kind": "dance", "id": "x"}), "does not match any"),
        (lambda d: d["phases"][-1].update(at_demos=[20, 400]), "at_demos [400] not reachable"),
        (lambda d: d["phases"][1].update(id="consent"), "repeated: ['consent']"),
        (lambda d: d["phases"][0].update(colour="red"), "Extra inputs are not permitted"),
    ],
)
def test_invalid_protocols_are_refused(mutate, expected: str) -> None:  # type: ignore[no-untyped-def]
    data = _paper_dict()
    mutate(data)
    with pytest.raises(ProtocolError, match=None) as info:
        parse_protocol(yaml.safe_dump(data), "mutated.yaml")
    assert "mutated.yaml" in str(info.value)
    assert expected in str(info.value)


def test_rc_without_initial_demos_is_refused() -> None:
    data = _paper_dict()
    del data["phases"][5]  # the shared 20 HC demos
    with pytest.raises(ProtocolError, match="needs shared hc_demos"):
        parse_protocol(yaml.safe_dump(data), "x.yaml")


def test_yaml_syntax_error_names_file() -> None:
    with pytest.raises(ProtocolError, match=r"bad\.yaml: not valid YAML"):
        parse_protocol("phases: [unclosed", "bad.yaml")


def test_missing_file_is_a_protocol_error(tmp_path: Path) -> None:
    with pytest.raises(ProtocolError, match="cannot read protocol"):
        load_protocol(tmp_path / "nope.yaml")


def test_the_online_fields_leave_older_protocols_hashes_alone() -> None:
    """A protocol that uses no online-study field has the canonical JSON it had before they
    existed (stored studies keep their hash); one that does keeps them through its snapshot."""
    import json

    from lfd_study.study.protocol import protocol_from_snapshot

    text = load_protocol(PROTOCOLS / "pilot.yaml")[0].canonical_json()
    for key in ("completion", "exclusions", "device_check", "attention_expected"):
        assert f'"{key}"' not in text
    online, _ = load_protocol(PROTOCOLS / "online_pilot.yaml")
    again = protocol_from_snapshot(json.loads(online.canonical_json()))
    assert again.sha256() == online.sha256()
    assert again.completion == online.completion
    assert again.exclusions.max_attention_failures == 0
    assert '"attention_expected":6' in online.canonical_json()


#: The hashes the shipped two-arm protocols had before this wave's fields existed (commit
#: 6961d82). A stored study is identified by its protocol's hash: a new field at its
#: default must leave these alone (drop it from the canonical JSON while at its default).
PINNED_HASHES = {
    "laskey2017_consistency.yaml": (
        "5dec6b659f31bb6eba950db5bcb113d26b7363b5961b1fa1680c9248b00d48ea"
    ),
    "laskey2017_singulation.yaml": (
        "a56f0364f701f5b1449057113f06036bf33575422643c84b1c4c824716538fe5"
    ),
    "pilot.yaml": "7bb96f91ada4d5337ec150ab4eeca1f100c0d0eaae1b6e85739fefefd59e5f7d",
}


@pytest.mark.parametrize("name", sorted(PINNED_HASHES))
def test_a_new_protocol_field_at_its_default_keeps_stored_hashes(name: str) -> None:
    protocol, _ = load_protocol(PROTOCOLS / name)
    assert protocol.sha256() == PINNED_HASHES[name], (
        f"{name}'s hash changed: a field added to the protocol model must be left out of "
        "canonical_json while at its default (see Protocol.canonical_json)"
    )
