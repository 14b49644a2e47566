"""Who drives an intervention rollout (HG-DAgger), decided by the server step by step.

The robot drives with its policy θ_k, streamed like teleoperation: the page sends a
command every step as it does when teleoperating, and while the robot drives the server
executes the policy's control instead (one forward pass per step, on the server). The
participant's `takeover` / `handback` requests switch the driver for the steps that follow;
the server's `driver` answer is the fact the page shows. The gate lives with its
connection's episode: a new `start` (a reload, a reconnect) begins with the robot driving,
so a take-over is never replayed — the page must hold the button again.
"""

from __future__ import annotations

from dataclasses import dataclass

from lfd_study.api.ws.protocol import DriverMessage, HandbackMessage, TakeoverMessage
from lfd_study.sim.rollout import Policy
from lfd_study.sim.state import SceneState

Control = tuple[float, float]


@dataclass
class DriverGate:
    robot: Policy
    human: bool = False

    def request(self, msg: TakeoverMessage | HandbackMessage, next_t: int) -> DriverMessage:
        """Apply a take-over or hand-back from the next step to execute on."""
        self.human = isinstance(msg, TakeoverMessage)
        return self.announce(next_t)

    def announce(self, next_t: int) -> DriverMessage:
        return DriverMessage(driver="human" if self.human else "robot", t=next_t)

    def control(self, state: SceneState, command: Control) -> tuple[Control, bool]:
        """(control to execute, whether the participant chose it) in `state`."""
        if self.human:
            return command, True
        u = self.robot.select_action(state)
        return (max(-1.0, min(1.0, float(u[0]))), max(-1.0, min(1.0, float(u[1])))), False
