"""A step's payload digest is the one every stored step carries: sha256 of
``canonical_json([state, rotation, extension, driver, raw_input])``. `clean_steps` composes
it from parts it already serialised (the state's quoted text, the raw input's canonical
JSON); a resend of a step stored before that change must still match its digest."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from lfd_study.db.models import Driver
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.world import SingulationWorld
from lfd_study.study.kernel.audit import canonical_json, sha256_hex
from lfd_study.study.kernel.steps import StepIn, clean_steps


def reference(state: str, control: tuple[float, float], driver: str, raw: Any) -> str:
    """The digest as it was always computed."""
    return sha256_hex(canonical_json([state, control[0], control[1], driver, raw]))


json_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.text()
    | st.floats(allow_nan=False, allow_infinity=False)
)
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(), inner, max_size=3),
    max_leaves=8,
)
control = st.floats(min_value=-1.0, max_value=1.0)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(st.text(), json_values, max_size=4),
    control,
    control,
    st.sampled_from(["human", "robot"]),
    st.none() | st.dictionaries(st.text(), json_values, max_size=4),
)
def test_digest_of_any_step_is_the_reference_digest(
    state: dict[str, Any],
    rotation: float,
    extension: float,
    driver: str,
    raw: dict[str, Any] | None,
) -> None:
    [clean] = clean_steps([StepIn(0, state, (rotation, extension), driver, raw)])
    assert clean.digest == reference(canonical_json(state), clean.control, driver, raw)


def test_digest_of_simulated_states_is_the_reference_digest() -> None:
    """States handed as SceneStates (the server's own) are quoted without json.dumps."""
    world = SingulationWorld(WorldConfig())
    world.reset_to(held_out_states(WorldConfig())[1])
    steps = []
    for t in range(40):
        state = world.state()
        world.step((-0.3, 1.0))
        raw = {"device": "gamepad", "id": "pad-0", "values": [t / 7, -0.0]}
        steps.append(StepIn(t, state, (-0.0, 1.0), Driver.HUMAN.value, raw))
    for step, clean in zip(steps, clean_steps(steps), strict=True):
        text = json.dumps(step.state.to_dict(), sort_keys=True, separators=(",", ":"))  # type: ignore[union-attr]
        assert clean.state == text
        assert clean.digest == reference(text, (-0.0, 1.0), "human", step.raw_input)
