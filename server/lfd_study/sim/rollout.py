"""The one rollout loop of the singulation task, the record it returns, the policy it drives.

Every caller that runs something in the world calls `rollout` or `rollout_batch`: the
supervisor's demonstrations and the CLI, synthetic participants teleoperating, RC rollouts
(the learning loops and the study server's robot), batched evaluation and `replay`. Five
hand-written loops used to disagree on whether `states` held the initial and the final
state — the place an off-by-one between states and labels would hide.

The convention, for every `Rollout`:

- `states[0]` is the initial state and `states[t + 1]` the state `controls[t]` led to, so
  `len(states) == len(controls) + 1` and `states[-1]` is the final state;
- `controls[t]` was chosen seeing `states[t]`, the frame shown at step `t`; a label for step
  `t` (what the supervisor would have done, given afterwards) belongs to `states[t]` too.
  `visited` (all states but the last) is what a labeller labels, index for index;
- the study stores step `t` as (`states[t]`, `controls[t]`); the final state is no step.

A policy answers `Policy`: `reset()` before each episode (or batch of episodes),
`select_action(state)` for the next step of one episode, `select_actions(states)` for one
step of each of several episodes stepped in lockstep (one batched forward pass for a
network). All speak normalised controls in [-1, 1]² (`Control`), as the world takes them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import singulated_batch
from lfd_study.sim.world import SingulationWorld

Control = NDArray[np.float64]
"""One normalised control (rotation, extension) in [-1, 1]², shape (2,)."""


@runtime_checkable
class Policy(Protocol):
    """The one face of everything that drives the robot: learners, supervisors, playback.

    `select_actions` gets the current states of episodes stepped in lockstep, in the order
    the episodes were started, the finished ones left out: a policy that remembers
    something per episode runs one episode at a time (`rollout`), not in a batch.
    """

    def reset(self) -> None:
        """Forget the previous episode; the loop calls it once before it starts."""
        ...

    def select_action(self, state: SceneState) -> Control:
        """The control for the next step of the current episode."""
        ...

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        """(B, 2) controls, one row per state, for B episodes stepped in lockstep."""
        ...


class StatewisePolicy(ABC):
    """A policy deciding one state at a time (supervisors, small learners, playback).

    Its batched answer is its single answers stacked, in order: the same numbers either
    way, so a batched rollout of it equals rolling its episodes out one by one.
    """

    def reset(self) -> None:  # noqa: B027 - a default on purpose: most have no memory
        """Nothing to forget by default."""

    @abstractmethod
    def select_action(self, state: SceneState) -> Control: ...

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        controls = [np.asarray(self.select_action(s), dtype=np.float64) for s in states]
        return np.array(controls, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class Rollout:
    """One episode, by the module's convention: `states` has one entry more than `controls`.

    `controls` are the ones the world executed (clipped to [-1, 1]²), shape (steps, 2).
    `success_step` is the number of steps after which the task was first singulated (0:
    already at the start), `None` if never within the horizon.
    """

    states: tuple[SceneState, ...]
    controls: NDArray[np.float64]
    success_step: int | None

    def __post_init__(self) -> None:
        if self.controls.shape != (len(self.states) - 1, 2):
            raise ValueError(
                f"{len(self.states)} states need controls of shape "
                f"({len(self.states) - 1}, 2), got {self.controls.shape}"
            )

    @property
    def steps(self) -> int:
        """Control steps taken."""
        return len(self.controls)

    @property
    def success(self) -> bool:
        return self.success_step is not None

    @property
    def initial_state(self) -> SceneState:
        return self.states[0]

    @property
    def final_state(self) -> SceneState:
        return self.states[-1]

    @property
    def visited(self) -> tuple[SceneState, ...]:
        """The states a control was chosen in: step `t`'s frame, what label `t` belongs to."""
        return self.states[:-1]

    def pairs(self) -> list[tuple[SceneState, Control]]:
        """(state, control executed in it) per step: a demonstration's training pairs."""
        return list(zip(self.visited, self.controls, strict=True))


def rollout_batch(
    policy: Policy,
    config: WorldConfig,
    initial_states: Sequence[SceneState],
    *,
    horizon: int | None = None,
    stop_on_success: bool = True,
) -> list[Rollout]:
    """Roll `policy` out from every initial state in lockstep: one `select_actions` per step.

    Each step asks the policy once for every unfinished episode and steps each world with
    its row. An episode ends when the task is singulated (with `stop_on_success`) or at
    `horizon` (default the config's). The success predicate is checked for the whole batch
    at once, with the same arithmetic as `SingulationWorld.is_success`, so the result is
    the same whatever the batch: `rollout` is this loop with one episode.
    """
    horizon = config.horizon if horizon is None else horizon
    policy.reset()
    worlds = []
    for state in initial_states:
        world = SingulationWorld(config)
        world.reset_to(state)
        worlds.append(world)
    states: list[list[SceneState]] = [[state] for state in initial_states]
    controls: list[list[Control]] = [[] for _ in worlds]
    success_step: list[int | None] = [0 if w.is_success() else None for w in worlds]
    active = [i for i in range(len(worlds)) if not (stop_on_success and success_step[i] == 0)]
    limit = config.success_distance_cm
    for t in range(horizon):
        if not active:
            break
        chosen = policy.select_actions([states[i][-1] for i in active])
        batch = np.clip(np.asarray(chosen, dtype=np.float64).reshape(len(active), 2), -1.0, 1.0)
        for row, i in enumerate(active):
            control = batch[row]
            worlds[i].step(control)
            controls[i].append(control)
            states[i].append(worlds[i].state())
        singulated = singulated_batch([states[i][-1].centers for i in active], limit)
        still_active = []
        for i, done in zip(active, singulated.tolist(), strict=True):
            if success_step[i] is None and done:
                success_step[i] = t + 1
            if not (stop_on_success and success_step[i] is not None):
                still_active.append(i)
        active = still_active
    return [
        Rollout(
            tuple(states[i]),
            np.array(controls[i], dtype=np.float64).reshape(-1, 2),
            success_step[i],
        )
        for i in range(len(worlds))
    ]


def rollout(
    policy: Policy,
    config: WorldConfig,
    initial_state: SceneState,
    *,
    horizon: int | None = None,
    stop_on_success: bool = True,
) -> Rollout:
    """One episode of `policy` from `initial_state` (`rollout_batch` with one episode)."""
    return rollout_batch(
        policy, config, [initial_state], horizon=horizon, stop_on_success=stop_on_success
    )[0]


class Playback(StatewisePolicy):
    """Recorded controls, in order, whatever the state: one episode at a time."""

    def __init__(self, controls: ArrayLike) -> None:
        self.controls = np.asarray(controls, dtype=np.float64).reshape(-1, 2)
        self._next = 0

    def reset(self) -> None:
        self._next = 0

    def select_action(self, state: SceneState) -> Control:
        control: Control = self.controls[self._next]
        self._next += 1
        return control


def replay(
    config: WorldConfig,
    initial_state: SceneState,
    controls: ArrayLike,
) -> Rollout:
    """The episode executing `controls` ((n, 2)) from `initial_state` gives (no stop).

    Replays from the initial state are bit-identical to the run that recorded the controls
    (the world is deterministic): this is how a stored trajectory's frames are rebuilt.
    """
    playback = Playback(controls)
    return rollout(
        playback, config, initial_state, horizon=len(playback.controls), stop_on_success=False
    )


def label_episode(policy: Policy, states: Sequence[SceneState]) -> list[Control]:
    """What `policy` would have done in each state of one episode: label `t` for `states[t]`.

    Retroactive labelling (RC): the states come from someone else's rollout, in order.
    """
    policy.reset()
    return [np.asarray(policy.select_action(s), dtype=np.float64) for s in states]
