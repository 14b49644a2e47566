"""A policy seen through a noise model: a synthetic participant's hand, the practice robot.

The noise acts on what the policy would do (the person's intent); the robot executes what
comes through — and stands still where nothing does (a participant who gives no input).
Since the last `reset`, `intended` keeps the policy's controls and `given` what came
through, with `None` where nothing did: an HC demonstration records `given` as its labels
(a missing one is dropped, never zero-labelled), a consistency study keeps both.

The noise is a stateless `LabelNoise` (`apply`) or a `TeleopModel`, a hand with a reaction
delay, reset with each episode.
"""

from __future__ import annotations

import numpy as np

from lfd_study.sim.rollout import Control, Policy, StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.noise import LabelNoise
from lfd_study.supervisors.participants import TeleopModel


class NoisyPolicy(StatewisePolicy):
    """`policy`'s control for each state, through `noise` (one episode at a time)."""

    def __init__(self, policy: Policy, noise: LabelNoise | TeleopModel) -> None:
        self.policy = policy
        self.noise = noise
        self.intended: list[Control] = []
        self.given: list[Control | None] = []

    def reset(self) -> None:
        self.policy.reset()
        if isinstance(self.noise, TeleopModel):
            self.noise.reset()
        self.intended = []
        self.given = []

    def select_action(self, state: SceneState) -> Control:
        intended = np.asarray(self.policy.select_action(state), dtype=np.float64)
        if isinstance(self.noise, TeleopModel):
            given: Control | None = self.noise.act(intended)
        else:
            given = self.noise.apply(intended)
        self.intended.append(intended)
        self.given.append(given)
        return np.zeros(2) if given is None else given
