"""Robot rollouts on the server: which robot drives each kind of rollout.

- ``watch_robot``: the scripted supervisor, standing in for "a trained robot performing the
  task successfully" (the paper showed a trained policy; the supervisor is the policy such
  training converges to, and it needs no weights before anyone has demonstrated).
- ``practice_rc``: the supervisor with strong Gaussian noise, so the rollout has mistakes
  worth correcting, and no learned policy is needed before the participant's first demo.
- ``rc_rollout``: the participant's current policy θ_k, loaded from its stored weights
  through this host's cache (:class:`~lfd_study.study.training.weights.LocalWeights`).

Each is a `sim.rollout.Policy` run by the one rollout loop; the engine stores step `t` as
(`states[t]`, `controls[t]`) of the `Rollout` — the frame a labeller sees at step `t`.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from lfd_study.sim.rollout import Policy, Rollout, rollout
from lfd_study.sim.state import SceneState
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.rollouts import RobotRolloutPlan
from lfd_study.study.sim_setup import world_config
from lfd_study.study.training.backends import LearningBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors import GaussianLabelNoise, NoisyPolicy, ScriptedSupervisor

PRACTICE_NOISE_STD = 0.6
#: Weights a server keeps loaded: ~100 `fast` policies (5 MB each) or one `paper` one (305 MB).
CACHE_BYTES = 512 * 2**20


class SimRuntime:
    """Runs the rollouts a :class:`RobotRolloutPlan` describes with the simulator."""

    def __init__(
        self,
        backend: LearningBackend | Callable[[], LearningBackend],
        weights: LocalWeights,
        cache_size: int = 64,
        cache_bytes: int = CACHE_BYTES,
    ) -> None:
        """`backend`, or a function that makes it when the first learned policy is needed:
        the web server passes one, so that torch is imported only by the first RC rollout
        (the supervisor's rollouts need no learner; torch costs ~250 MB of RSS). `weights`
        fetches a policy's stored weights into this host's cache.

        The loaded policies are kept by recent use, up to `cache_size` of them and
        `cache_bytes` of weights: every live RC or HG session drives its own θ, and a cache
        smaller than the sessions reloads (and re-warms) a policy at every episode start."""
        self._backend = backend
        self.weights = weights
        self._policies: OrderedDict[tuple[str, str], Policy] = OrderedDict()
        self._cache_size = cache_size
        self._cache_bytes = cache_bytes

    def learned(
        self, sha256: str, preset: str, settings: Settings, legacy_path: str | None = None
    ) -> Policy:
        """The trained policy with weights `sha256` (cached): what RC and HG rollouts drive
        with. `legacy_path`: a pre-0400 policy's file, if the store lacks its weights."""
        key = (sha256, preset)
        if key in self._policies:
            self._policies.move_to_end(key)
            return self._policies[key]
        if callable(self._backend):
            self._backend = self._backend()
        path = self.weights.path(sha256, legacy_path)
        policy = self._backend.policy(path, preset=preset, settings=settings)
        self._policies[key] = policy
        while len(self._policies) > 1 and (
            len(self._policies) > self._cache_size or self._held_bytes() > self._cache_bytes
        ):
            self._policies.popitem(last=False)
        return policy

    def _held_bytes(self) -> int:
        return sum(int(getattr(p, "nbytes", 0)) for p in self._policies.values())

    def policy(self, plan: RobotRolloutPlan) -> Policy:
        """The robot that drives `plan`'s rollout."""
        settings = Settings.model_validate(plan.settings)
        if plan.kind == "rc_rollout":
            if plan.policy_sha256 is None or plan.policy_preset is None:
                raise ValueError("an rc_rollout plan needs a policy")
            return self.learned(
                plan.policy_sha256, plan.policy_preset, settings, plan.policy_legacy_path
            )
        supervisor = ScriptedSupervisor(world_config(settings))
        if plan.kind == "watch_robot":
            return supervisor
        noise = GaussianLabelNoise(
            PRACTICE_NOISE_STD, np.random.default_rng(plan.initial_state_seed)
        )
        return NoisyPolicy(supervisor, noise)

    def run(self, plan: RobotRolloutPlan) -> Rollout:
        settings = Settings.model_validate(plan.settings)
        initial = SceneState.from_json(plan.initial_state)
        return rollout(self.policy(plan), world_config(settings), initial)
