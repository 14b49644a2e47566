from __future__ import annotations

import numpy as np

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import polygon_area_centroid, world_vertices
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.render import (
    OBJECT_RGB,
    SUCCESS_RGB,
    render_color,
    render_policy_view,
    render_policy_views,
)
from lfd_study.sim.state import ObjectState, RobotState, SceneState


def test_policy_view_is_binary_of_the_configured_size(
    config: WorldConfig, initial_state: SceneState
) -> None:
    image = render_policy_view(initial_state, config)
    assert image.shape == (config.policy_resolution,) * 2
    assert image.dtype == np.uint8
    assert set(np.unique(image)) == {0, 255}
    assert render_policy_view(initial_state, config, resolution=96).shape == (96, 96)


def test_policy_view_covers_the_objects_area(
    config: WorldConfig, initial_state: SceneState
) -> None:
    res = 256
    image = render_policy_view(initial_state, config, resolution=res)
    area = sum(polygon_area_centroid(world_vertices(o))[0] for o in initial_state.objects)
    pixel_area = (config.table_size_cm / res) ** 2
    gripper = np.pi * config.gripper_radius_cm**2
    drawn = (image > 0).sum() * pixel_area
    perimeter = sum(
        float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum())
        for p in (world_vertices(o) for o in initial_state.objects)
    )
    # Rasterising includes boundary pixels: allow one pixel around the outline.
    assert abs(drawn - area - gripper) < perimeter * config.table_size_cm / res


def test_policy_view_puts_the_far_edge_on_top(config: WorldConfig) -> None:
    square = ((-3.0, -3.0), (3.0, -3.0), (3.0, 3.0), (-3.0, 3.0))
    state = SceneState(
        step=0,
        robot=RobotState(0.0, 25.0, (60.0, 25.0)),
        objects=(ObjectState(square, (20.0, 100.0), 0.0), ObjectState(square, (26.0, 100.0), 0.0)),
    )
    image = render_policy_view(state, config, resolution=120)
    rows, cols = np.nonzero(image)
    top = rows < 60
    assert cols[top].max() < 40  # objects: top left
    assert np.all((cols[~top] > 55) & (cols[~top] < 65))  # gripper: bottom middle


def test_renderers_are_pure(config: WorldConfig, initial_state: SceneState) -> None:
    before = initial_state.to_json()
    first = render_policy_view(initial_state, config)
    first[:] = 7  # the caller owns the array it got
    assert np.array_equal(
        render_policy_view(initial_state, config) > 0, render_policy_view(initial_state, config) > 0
    )
    assert not np.any(render_policy_view(initial_state, config) == 7)
    assert np.array_equal(render_color(initial_state, config), render_color(initial_state, config))
    assert initial_state.to_json() == before


def test_color_view_draws_red_objects_and_success_rings(config: WorldConfig) -> None:
    square = ((-3.0, -3.0), (3.0, -3.0), (3.0, 3.0), (-3.0, 3.0))
    robot = RobotState(0.0, 25.0, (60.0, 25.0))
    apart = SceneState(
        step=0,
        robot=robot,
        objects=(ObjectState(square, (30.0, 60.0), 0.0), ObjectState(square, (80.0, 60.0), 0.0)),
    )
    image = render_color(apart, config, size=256)
    assert image.shape == (256, 256, 3)
    assert image.dtype == np.uint8
    assert np.all(image == OBJECT_RGB, axis=2).sum() > 100
    assert np.all(image == SUCCESS_RGB, axis=2).sum() > 50
    plain = render_color(apart, config, size=256, show_success=False)
    assert np.all(plain == SUCCESS_RGB, axis=2).sum() == 0


def test_batched_policy_views_equal_single_renders(config: WorldConfig) -> None:
    states = held_out_states(config)
    for resolution in (32, 64):
        batch = render_policy_views(states, config, resolution)
        ones = render_policy_views(states, config, resolution, value=1)
        for image, state in zip(batch, states, strict=True):
            assert np.array_equal(image, render_policy_view(state, config, resolution))
        assert np.array_equal(ones, batch // 255)
    assert render_policy_views([], config, 32).shape == (0, 32, 32)
