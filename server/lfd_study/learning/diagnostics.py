"""What a learning curve's point says beyond success: stalls, retreats, label conflicts.

These are the measurements that explain an RC collapse (see docs/ablation.md):

- `stalled_steps`: evaluation steps in which the tip barely moved. A regression head that
  averages "back off" with "advance" answers a near-zero extension and the arm parks.
- `retreat_fraction`: labels that retract the arm. The planning supervisor tells a robot
  that drove into the pile to back off and go around; in its own demonstrations it
  rarely does.
- `label_conflicts`: among pairs of frames whose 32-px binary images are (nearly) the
  same, the fraction whose labels differ by more than half the control range. No
  function of the image can fit both labels of such a pair; a regression fits their mean.
  The images are rendered at a fixed resolution whatever the learner sees, so the figure
  is a property of the labels, comparable across cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from lfd_study.learning.loops import LabelledTrajectory
from lfd_study.learning.observations import render_observations
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Rollout
from lfd_study.sim.state import SceneState

#: A step is stalled when the tip moves less than this (a full-speed step moves ~1 cm).
STALL_CM = 0.05
#: A label retreats when it retracts the arm by more than this (normalised extension).
RETREAT_EXTENSION = -0.25
#: Near-identical frames: at most this many of the 32×32 binary pixels differ.
NEAR_PIXELS = 2
CONFLICT_RESOLUTION = 32
#: Labels conflict when they differ by more than this on either axis (range is 2).
CONFLICT_DISTANCE = 0.5


def stalled_steps(rollouts: Sequence[Rollout]) -> int:
    """Steps, over all rollouts, after which the tip had moved less than `STALL_CM`."""
    total = 0
    for r in rollouts:
        tips = [s.robot.gripper_position for s in r.states]
        moved = np.linalg.norm(np.diff(np.asarray(tips, np.float64), axis=0), axis=1)
        total += int((moved < STALL_CM).sum())
    return total


def _labels(
    trajectories: Sequence[LabelledTrajectory[SceneState, NDArray[np.float64]]],
) -> NDArray[np.float64]:
    labels = [u for t in trajectories for _, u in t.labelled_pairs()]
    return np.asarray(labels, np.float64).reshape(-1, 2)


def retreat_fraction(
    trajectories: Sequence[LabelledTrajectory[SceneState, NDArray[np.float64]]],
) -> float:
    """Fraction of labels whose extension is below `RETREAT_EXTENSION`."""
    labels = _labels(trajectories)
    return float((labels[:, 1] < RETREAT_EXTENSION).mean()) if len(labels) else float("nan")


@dataclass(frozen=True)
class LabelConflicts:
    """Pairs of near-identical frames, and how many of them carry conflicting labels."""

    near_pairs: int
    conflicting: int

    @property
    def fraction(self) -> float:
        return self.conflicting / self.near_pairs if self.near_pairs else 0.0


def label_conflicts(
    trajectories: Sequence[LabelledTrajectory[SceneState, NDArray[np.float64]]],
    config: WorldConfig,
) -> LabelConflicts:
    """Near-identical frame pairs (Hamming ≤ `NEAR_PIXELS`) with labels > 0.5 apart."""
    states = [s for t in trajectories for s, _ in t.labelled_pairs()]
    labels = _labels(trajectories)
    if len(states) < 2:
        return LabelConflicts(0, 0)
    images = render_observations(states, config, CONFLICT_RESOLUTION).reshape(len(states), -1)
    bits = torch.from_numpy(images.astype(np.float32))
    ones = bits.sum(dim=1)
    near = conflicting = 0
    chunk = 512
    for start in range(0, len(states), chunk):
        block = bits[start : start + chunk]
        # Hamming distance |a| + |b| − 2 a·b, exact in float32 for 1 024 pixels.
        hamming = ones[start : start + chunk, None] + ones[None, :] - 2.0 * block @ bits.T
        rows, cols = np.nonzero(hamming.numpy() <= NEAR_PIXELS)
        keep = cols > rows + start  # each unordered pair once, no self-pairs
        rows, cols = rows[keep] + start, cols[keep]
        gap = np.abs(labels[rows] - labels[cols]).max(axis=1)
        near += len(rows)
        conflicting += int((gap > CONFLICT_DISTANCE).sum())
    return LabelConflicts(near, conflicting)
