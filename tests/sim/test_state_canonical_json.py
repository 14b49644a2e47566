"""`SceneState.to_canonical_json` writes exactly the generic encoder's bytes.

The study stores every executed step's state in this form and compares resends by the
digest of it, so any difference in one byte would turn a resend into a conflict and make
stored states disagree with re-encoded ones. The encoder keeps what did not change since
the step before (vertices, a resting object's pose), so it is checked on real episodes
(objects moving, then resting), on arbitrary values, and against its cache's edge cases.
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lfd_study.sim import state as state_module
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.world import SingulationWorld


def generic(state: SceneState) -> str:
    return json.dumps(state.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)


def test_real_episodes_are_written_byte_for_byte() -> None:
    config = WorldConfig()
    checked = moved = 0
    # v2's piles lie ahead of the robot's home pose, where this fixed sweep meets them.
    for initial in held_out_states(config, version="singulation-states-v2")[:4]:
        world = SingulationWorld(config)
        world.reset_to(initial)
        previous = None
        for t in range(160):
            state = world.state()
            assert state.to_canonical_json() == generic(state)
            # And again: the second call is answered from the cache.
            assert state.to_canonical_json() == generic(state)
            if previous is not None and previous.centers != state.centers:
                moved += 1
            previous = state
            world.step((0.6 if t < 80 else -0.6, 1.0 if t < 80 else -1.0))
            checked += 1
    assert checked == 640
    assert moved > 20  # the episodes pushed objects: the cache saw poses change


finite = st.floats(allow_nan=False, allow_infinity=False)
pair = st.tuples(finite, finite)


@st.composite
def objects(draw: st.DrawFn) -> ObjectState:
    return ObjectState(
        vertices=tuple(draw(st.lists(pair, min_size=1, max_size=6))),
        position=draw(pair),
        angle=draw(finite),
        velocity=draw(pair),
        angular_velocity=draw(finite),
    )


@settings(max_examples=300, deadline=None)
@given(
    st.integers(min_value=0, max_value=10**6),
    st.lists(objects(), max_size=5),
    finite,
    finite,
    pair,
    pair,
)
def test_arbitrary_finite_states_are_written_byte_for_byte(
    step: int,
    objs: list[ObjectState],
    rotation: float,
    extension: float,
    tip: tuple[float, float],
    tip_velocity: tuple[float, float],
) -> None:
    state = SceneState(step, RobotState(rotation, extension, tip, tip_velocity), tuple(objs))
    assert state.to_canonical_json() == generic(state)
    assert state.to_canonical_json() == generic(state)


def _scene(obj: ObjectState) -> SceneState:
    return SceneState(3, RobotState(0.1, 40.0, (1.0, 2.0)), (obj,))


def test_a_resting_pose_is_reused_only_when_its_bits_are_the_same() -> None:
    vertices = ((1.0, 2.0), (3.0, -4.0), (0.5, 0.25))
    for first, second in [
        ((0.0, 0.0), (-0.0, 0.0)),  # equal as floats, written differently
        ((-0.0, -0.0), (0.0, 0.0)),
        ((1.0, 2.0), (1.0, 2.0000000000000004)),  # one ulp apart
    ]:
        a = ObjectState(vertices, (10.0, 20.0), 0.0, first, 0.0)
        b = ObjectState(vertices, (10.0, 20.0), 0.0, second, 0.0)
        for s in (_scene(a), _scene(b), _scene(a)):  # same vertices tuple each time
            assert s.to_canonical_json() == generic(s)
    spun = ObjectState(vertices, (10.0, 20.0), -0.0, (0.0, 0.0), -0.0)
    assert '"angle":-0.0' in _scene(spun).to_canonical_json()


def test_values_the_fast_path_does_not_vouch_for_go_through_json_dumps() -> None:
    vertices = ((1.0, 2.0), (3.0, 4.0))
    ints = ObjectState(vertices, (1, 2), 0, (0, 0), 0)  # type: ignore[arg-type]
    state = _scene(ints)
    assert state.to_canonical_json() == generic(state)
    assert '"position":[1,2]' in state.to_canonical_json()  # ints stay ints, as json writes
    lists = ObjectState(([1.0, 2.0],), (1.0, 2.0), 0.0)  # type: ignore[arg-type]
    assert _scene(lists).to_canonical_json() == generic(_scene(lists))
    flag = SceneState(True, RobotState(0.0, 1.0, (0.0, 0.0)), ())  # type: ignore[arg-type]
    assert flag.to_canonical_json() == generic(flag)
    for bad in (math.nan, math.inf, -math.inf):
        broken = _scene(ObjectState(vertices, (1.0, bad), 0.0))
        with pytest.raises(ValueError, match="not JSON compliant"):
            broken.to_canonical_json()
        with pytest.raises(ValueError, match="not JSON compliant"):
            generic(broken)


def test_the_cache_stays_correct_when_it_is_full() -> None:
    limit = state_module._OBJECT_JSON_MAX
    config = WorldConfig()
    world = SingulationWorld(config)
    world.reset_to(held_out_states(config)[0])
    kept = world.state()
    for i in range(limit + 10):  # new vertices tuples until the cache is cleared
        vertices = ((float(i), 1.0), (2.0, float(i)))
        s = _scene(ObjectState(vertices, (float(i), 0.5), 0.25))
        assert s.to_canonical_json() == generic(s)
    assert len(state_module._OBJECT_JSON) <= limit
    assert kept.to_canonical_json() == generic(kept)
