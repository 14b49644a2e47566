"""Robot rollouts on the server: which robot drives each kind of rollout.

- ``watch_robot``: the scripted supervisor, standing in for "a trained robot performing the
  task successfully" (the paper showed a trained policy; the supervisor is the policy such
  training converges to, and it needs no weights before anyone has demonstrated).
- ``practice_rc``: the supervisor with strong Gaussian noise, so the rollout has mistakes
  worth correcting, and no learned policy is needed before the participant's first demo.
- ``rc_rollout``: the participant's current policy θ_k, loaded from its weights file.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from lfd_study.sim.state import SceneState
from lfd_study.study.protocol import Settings
from lfd_study.study.rollouts import RolloutPlan, RolloutResult
from lfd_study.study.training.backends import Controller, LearningBackend
from lfd_study.study.world import Actor, rollout, world_config
from lfd_study.supervisors import GaussianLabelNoise, ScriptedSupervisor

PRACTICE_NOISE_STD = 0.6


class SimRuntime:
    """Runs the rollouts a :class:`RolloutPlan` describes with the simulator."""

    def __init__(self, backend: LearningBackend, cache_size: int = 8) -> None:
        self.backend = backend
        self._controllers: OrderedDict[tuple[str, str], Controller] = OrderedDict()
        self._cache_size = cache_size

    def _controller(self, path: str, preset: str, settings: Settings) -> Controller:
        key = (path, preset)
        if key in self._controllers:
            self._controllers.move_to_end(key)
            return self._controllers[key]
        controller = self.backend.controller(Path(path), preset=preset, settings=settings)
        self._controllers[key] = controller
        while len(self._controllers) > self._cache_size:
            self._controllers.popitem(last=False)
        return controller

    def actor(self, plan: RolloutPlan) -> Actor:
        settings = Settings.model_validate(plan.settings)
        config = world_config(settings)
        if plan.kind == "rc_rollout":
            if plan.policy_path is None or plan.policy_preset is None:
                raise ValueError("an rc_rollout plan needs a policy")
            controller = self._controller(plan.policy_path, plan.policy_preset, settings)

            def policy_act(state: SceneState) -> tuple[float, float]:
                return controller(state.to_json())

            return policy_act
        supervisor = ScriptedSupervisor(config)
        if plan.kind == "watch_robot":

            def demo_act(state: SceneState) -> tuple[float, float]:
                u = supervisor.act(state)
                return float(u[0]), float(u[1])

            return demo_act
        noise = GaussianLabelNoise(
            PRACTICE_NOISE_STD, np.random.default_rng(plan.initial_state_seed)
        )

        def practice_act(state: SceneState) -> tuple[float, float]:
            u = noise.apply(supervisor.act(state))
            assert u is not None
            return float(u[0]), float(u[1])

        return practice_act

    def run(self, plan: RolloutPlan) -> RolloutResult:
        settings = Settings.model_validate(plan.settings)
        result = rollout(world_config(settings), plan.initial_state, self.actor(plan))
        return RolloutResult(result.states, result.controls, result.success)
