"""Simulator speed: the env against a bare pymunk loop with the same bodies and sub-steps.

Prints steps/s on one core for (a) the bare pymunk loop — the lower bound: the same space,
the control body set to the env run's velocity once per control step, nothing else, its
sub-steps called as the world calls them (chipmunk directly; also shown through pymunk's
`Space.step`, the slower public path); (b) the
env core without the policy-view render (clip and scale the control, follow the joint path, read
the `SceneState`, check success: everything `SingulationEnv.step` does but the image);
(c) `SingulationEnv.step` itself, rendering the policy view. Each figure is the best of
several repeats, since other work shares the machine. Targets from issue 2: (b) costs at
most 1.5x (a), and (c) reaches 2000 steps/s.

    python benchmarks/bench_sim.py [--steps N] [--repeats R] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable

import numpy as np
import pymunk

from lfd_study.sim import chipmunk_calls
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.env import SingulationEnv
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld


def _pin_to_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    return "not pinned (no sched_setaffinity)"


def _controls(steps: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    holds = rng.integers(1, 10, size=steps)
    return np.repeat(rng.uniform(-1, 1, size=(steps, 2)), holds, axis=0)[:steps]


def _best_rate(run: Callable[[], int], repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        started = time.perf_counter()
        steps = run()
        best = max(best, steps / (time.perf_counter() - started))
    return best


def substep_velocities(config: WorldConfig, state: SceneState, controls: np.ndarray) -> list:
    """The control body's velocity at every control step of an env run (recorded untimed),
    so that the bare loops simulate the same motion and the same contacts."""
    world = SingulationWorld(config)
    world.reset_to(state)
    control = next(b for b in world.space.bodies if b.body_type == pymunk.Body.KINEMATIC)
    velocities = []
    substeps = world._substeps

    def recording_substeps(space: pymunk.Space, address: int, dt: float, n: int) -> None:
        velocities.append(tuple(control.velocity))
        substeps(space, address, dt, n)

    world._substeps = recording_substeps  # type: ignore[method-assign]
    for action in controls:
        world.step(action)
    return velocities


def bare_pymunk(
    config: WorldConfig, state: SceneState, controls: np.ndarray, *, direct: bool
) -> Callable[[], int]:
    """The same space stepped with nothing else: through `Space.step` (pymunk's public
    API), or, with `direct`, through chipmunk's `cpSpaceStep` as the world itself does for
    all but the first sub-step of a control step (the stricter lower bound)."""
    velocities = substep_velocities(config, state, controls)

    def run() -> int:
        world = SingulationWorld(config)
        world.reset_to(state)
        space = world.space
        control = next(b for b in space.bodies if b.body_type == pymunk.Body.KINEMATIC)
        dt, substeps = config.physics_dt, config.substeps
        step_space, handle = chipmunk_calls.space_step, chipmunk_calls.address(space._space)
        for velocity in velocities:
            control.velocity = velocity
            if direct:
                space.step(dt)
                for _ in range(substeps - 1):
                    step_space(handle, dt)
            else:
                for _ in range(substeps):
                    space.step(dt)
        return len(controls)

    return run


def env_core(config: WorldConfig, state: SceneState, controls: np.ndarray) -> Callable[[], int]:
    def run() -> int:
        world = SingulationWorld(config)
        world.reset_to(state)
        for control in controls:
            world.step(control)
            is_singulated(world.state(), config)
        return len(controls)

    return run


def env_with_render(
    config: WorldConfig, state: SceneState, controls: np.ndarray
) -> Callable[[], int]:
    def run() -> int:
        env = SingulationEnv(config)
        env.reset(options={"state": state})
        actions = controls.astype(np.float32)
        for action in actions:
            env.step(action)
        return len(actions)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    pinning = _pin_to_one_core()
    config = WorldConfig(horizon=10**9)
    state = held_out_states(config)[0]
    controls = _controls(args.steps)
    loops = [
        bare_pymunk(config, state, controls, direct=False),
        bare_pymunk(config, state, controls, direct=True),
        env_core(config, state, controls),
        env_with_render(config, state, controls),
    ]
    best = [0.0] * len(loops)
    for _ in range(args.repeats):  # interleaved, so a busy spell hurts all loops alike
        for k, loop in enumerate(loops):
            best[k] = max(best[k], _best_rate(loop, 1))
    public, bare, core, full = best
    report = {
        "cpu": pinning,
        "substeps": config.substeps,
        "physics_dt": config.physics_dt,
        "policy_resolution": config.policy_resolution,
        "bare_pymunk_space_step_steps_per_s": public,
        "bare_pymunk_steps_per_s": bare,
        "env_no_render_steps_per_s": core,
        "env_with_render_steps_per_s": full,
        "overhead_no_render": bare / core,
        "overhead_with_render": bare / full,
        "target_overhead_no_render_max": 1.5,
        "target_env_with_render_min_steps_per_s": 2000,
    }
    if args.json:
        print(json.dumps(report))
        return
    print(f"one core ({pinning}); {config.substeps} sub-steps of {config.physics_dt} s per step")
    print(f"{'loop':32s} {'steps/s':>10s} {'time vs bare':>14s}")
    print(f"{'bare pymunk, Space.step':32s} {public:10.0f} {bare / public:13.2f}x")
    print(f"{'bare pymunk, direct (bound)':32s} {bare:10.0f} {1.0:13.2f}x")
    print(f"{'env, no render':32s} {core:10.0f} {bare / core:13.2f}x   (target <= 1.5x)")
    res = config.policy_resolution
    label = f"env + {res}x{res} policy view"
    print(f"{label:32s} {full:10.0f} {bare / full:13.2f}x   (target >= 2000 steps/s)")


if __name__ == "__main__":
    main()
