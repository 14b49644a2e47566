"""A committed supervisor: the planner's pushes, without its retreats and re-plans.

`ScriptedSupervisor` re-plans from scratch in every state. On its own demonstrations that
is harmless (it retracts the arm in under 2 % of its labels), but on the states a poorly
trained robot drives into it often says "back off and go around" — a third to a half of
its labels in failed robot rollouts — and from one state to the next its choice of object
and path flips. A regression policy fits the mean of "back off" and "advance" and stalls.
A person labelling a video is unlikely to behave like that; they keep to the push they
have in mind.

This supervisor keeps the planner's candidate pushes (object × heading, push length,
blocked and off-table penalties) and its push control, and changes three things, all
without memory, so that it still labels any state on its own:

1. it only pushes *away from the robot* (headings within `cone_deg` of the line from the
   base through the object), so every pre-push point lies on the robot's side;
2. it commits: while the tip touches an object it keeps pushing that object, steering
   along the best free heading, and otherwise it heads straight for the nearest pre-push
   point (no detours around the pile);
3. it never retreats: its extension command is never negative (the arm sweeps sideways
   instead), and pushes that could only be reached by retracting are not considered.

`may_retract=True` keeps 1 and 2 but lets it retract straight towards its push when the
tip is past it. Measured on states v2: a robot trained on 20 demonstrations overshoots
the pile to the arm's full extension in about half of its rollout states; there a
supervisor that never retracts can only sweep sideways beyond the pile, and its labels
("rotate, extension 0") teach nothing that recovers (docs/ablation.md).
"""

from __future__ import annotations

import math

import numpy as np

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.supervisors.scripted import (
    FloatArray,
    ScriptedSupervisor,
    SupervisorParams,
    _Scene,
)


class CommittedSupervisor(ScriptedSupervisor):
    """State feedback that commits to its push and never retracts the arm."""

    def __init__(
        self,
        config: WorldConfig,
        params: SupervisorParams | None = None,
        *,
        cone_deg: float = 60.0,
        retract_slack_cm: float = 2.0,
        commit_penalty_cm: float = 200.0,
        may_retract: bool = False,
    ) -> None:
        super().__init__(config, params)
        self.may_retract = may_retract
        self.cos_cone = math.cos(math.radians(cone_deg))
        self.retract_slack_cm = retract_slack_cm
        self.commit_penalty_cm = commit_penalty_cm

    def select_action(self, state: SceneState) -> FloatArray:
        """Normalised control in [-1, 1]² with a non-negative extension."""
        if is_singulated(state, self.config):
            return np.zeros(2)
        scene = _Scene.of(state, self.config)
        candidates = self._candidates(scene)
        base = np.asarray(self.config.base_position_cm, dtype=np.float64)
        radial = scene.centers[candidates.obj] - base
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
        forward = (candidates.heading * radial).sum(axis=1) >= self.cos_cone
        tip_reach = float(np.linalg.norm(scene.gripper - base))
        pre_reach = np.linalg.norm(candidates.pre_push - base, axis=1)
        needs_retreat = pre_reach < tip_reach - self.retract_slack_cm
        approach = np.linalg.norm(candidates.pre_push - scene.gripper, axis=1)
        cost = candidates.penalty + approach
        if self.may_retract:
            needs_retreat = np.zeros_like(needs_retreat)
        cost = cost + self.params.infeasible_penalty_cm * (~forward | needs_retreat)
        touched = scene.touched_object(self.params.contact_cm)
        if touched is not None:
            cost = cost + self.commit_penalty_cm * (candidates.obj != touched)
        choice = int(np.argmin(cost))
        i, heading = int(candidates.obj[choice]), candidates.heading[choice]
        if touched == i or candidates.in_contact[choice] or self._in_push_zone(scene, i, heading):
            control = self._push(scene, i, heading)
        else:
            control = self._move_towards(scene, candidates.pre_push[choice], exact=True)
        if self.may_retract:
            return control
        return self._no_retreat(scene, control, candidates.pre_push[choice])

    def _no_retreat(self, scene: _Scene, control: FloatArray, target: FloatArray) -> FloatArray:
        """Clip the extension at zero; if nothing is left, rotate towards `target`."""
        out = np.array([control[0], max(float(control[1]), 0.0)])
        if float(np.abs(out).max()) < 0.05:
            base = np.asarray(self.config.base_position_cm, dtype=np.float64)
            bearing = math.atan2(-(target[0] - base[0]), target[1] - base[1])
            out = np.array([1.0 if bearing > scene.joints[0] else -1.0, 0.0])
        return out
