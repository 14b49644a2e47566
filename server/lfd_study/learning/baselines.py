"""What trivial and expert policies achieve on a state set: the bars a learner must clear.

Three baselines on a set of initial states (by default the 30 held-out states of a
state-set version):

- the scripted supervisor (the expert the learners imitate; the ceiling);
- the best constant control of a fine grid (11 rotations × 11 extensions in [-1, 1]²),
  with the control that achieves it: a policy that ignores its camera;
- a uniformly random control at every step (seeded per state).

A learned policy's success means something only next to these, so every success figure
(learn-curve, report, dashboard) shows them. Computing them costs a minute or two of
physics, so `held_out_baselines` caches them per (state-set version, world config,
grid): first in the copy shipped with the package for the default world, then in a
cache directory.

Constant controls: a constant control's gripper path is known before any physics runs
(the joints step by the control, clamped at their limits), and objects at rest stay at
rest until something touches them. A constant whose path never comes within
`_CONTACT_MARGIN_CM` of an object's bounding circle therefore fails without being
simulated; every other one is simulated in full (a test checks the two agree).

Torch-free: the CLI and the report use it without loading the learner.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import forward_kinematics
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.rollout import Control, StatewisePolicy, rollout
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_sets import STATE_SET_VERSION, state_set
from lfd_study.supervisors.scripted import ScriptedSupervisor

FloatArray = npt.NDArray[np.float64]

#: Bump when what is computed changes, so cached figures are recomputed.
BASELINES_FORMAT = 1
GRID_ROTATION: tuple[float, ...] = tuple(round(float(v), 10) for v in np.linspace(-1, 1, 11))
GRID_EXTENSION: tuple[float, ...] = GRID_ROTATION
RANDOM_SEED = 0
_CONTACT_MARGIN_CM = 2.0
_PATH_SAMPLES_PER_STEP = 4
_PACKAGED = "baselines_data"


@dataclass(frozen=True)
class Baseline:
    """Successes of one policy over a set of states (`control`: the constant, if any)."""

    name: str
    successes: int
    states: int
    control: tuple[float, float] | None = None

    @property
    def success_rate(self) -> float:
        return self.successes / self.states if self.states else math.nan

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["control"] = None if self.control is None else list(self.control)
        data["success_rate"] = self.success_rate
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Baseline:
        control = data.get("control")
        return cls(
            str(data["name"]),
            int(data["successes"]),
            int(data["states"]),
            None if control is None else (float(control[0]), float(control[1])),
        )


@dataclass(frozen=True)
class Baselines:
    """The three baselines on one set of states, and every constant of the grid."""

    state_set_version: str
    states: str
    supervisor: Baseline
    best_constant: Baseline
    random: Baseline
    constants: tuple[Baseline, ...]
    fingerprint: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": BASELINES_FORMAT,
            "state_set_version": self.state_set_version,
            "states": self.states,
            "fingerprint": self.fingerprint,
            "supervisor": self.supervisor.to_dict(),
            "best_constant": self.best_constant.to_dict(),
            "random": self.random.to_dict(),
            "constants": [c.to_dict() for c in self.constants],
        }

    def summary(self) -> dict[str, Any]:
        """The three figures a success plot shows next to a learner (no grid)."""
        return {
            "state_set_version": self.state_set_version,
            "states": self.states,
            "supervisor": self.supervisor.success_rate,
            "best_constant": self.best_constant.success_rate,
            "best_constant_control": self.best_constant.control,
            "random": self.random.success_rate,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Baselines:
        return cls(
            str(data["state_set_version"]),
            str(data["states"]),
            Baseline.from_dict(data["supervisor"]),
            Baseline.from_dict(data["best_constant"]),
            Baseline.from_dict(data["random"]),
            tuple(Baseline.from_dict(c) for c in data["constants"]),
            str(data["fingerprint"]),
        )


def fingerprint(config: WorldConfig, version: str, states: str) -> str:
    """What the figures depend on: world, state set, which states, grid, seed, format."""
    key = {
        "world": config.to_dict(),
        "state_set": state_set(version).to_dict(),
        "states": states,
        "grid": [GRID_ROTATION, GRID_EXTENSION],
        "random_seed": RANDOM_SEED,
        "format": BASELINES_FORMAT,
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def constant_path(config: WorldConfig, state: SceneState, control: FloatArray) -> FloatArray:
    """Points along the gripper's commanded path under a constant control (horizon steps)."""
    scale = config.bounds.scale
    drot, dext = (np.clip(control, -1.0, 1.0) * scale).tolist()
    rotation, extension = state.robot.rotation, state.robot.extension
    (r_low, r_high), (e_low, e_high) = config.rotation_limits_rad, config.extension_limits_cm
    joints = [(rotation, extension)]
    for _ in range(config.horizon):
        rotation = min(max(rotation + drot, r_low), r_high)
        extension = min(max(extension + dext, e_low), e_high)
        joints.append((rotation, extension))
    corners = np.array([forward_kinematics(config, r, e) for r, e in joints])
    fractions = np.arange(1, _PATH_SAMPLES_PER_STEP + 1) / _PATH_SAMPLES_PER_STEP
    chords = corners[:-1, None, :] + fractions[None, :, None] * np.diff(corners, axis=0)[:, None]
    return np.vstack([corners[:1], chords.reshape(-1, 2)])


def may_touch(config: WorldConfig, state: SceneState, control: FloatArray) -> bool:
    """Whether a constant control's path comes near any object (else it cannot succeed)."""
    path = constant_path(config, state, control)
    reach = config.gripper_radius_cm + _CONTACT_MARGIN_CM
    for obj in state.objects:
        radius = max(math.hypot(x, y) for x, y in obj.vertices)
        gaps = np.hypot(*(path - np.asarray(obj.position)).T)
        if float(gaps.min()) < radius + reach:
            return True
    return False


class ConstantPolicy(StatewisePolicy):
    """One control whatever the state: a policy that ignores its camera."""

    def __init__(self, control: FloatArray) -> None:
        self.control = np.asarray(control, dtype=np.float64)

    def select_action(self, state: SceneState) -> Control:
        return self.control


class UniformPolicy(StatewisePolicy):
    """A uniformly random control in [-1, 1]² at every step."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def select_action(self, state: SceneState) -> Control:
        return self.rng.uniform(-1.0, 1.0, 2)


def constant_successes(
    config: WorldConfig, states: Sequence[SceneState], control: FloatArray
) -> int:
    """On how many states the constant control singulates within the horizon."""
    policy = ConstantPolicy(control)
    return sum(
        rollout(policy, config, state).success
        for state in states
        if may_touch(config, state, policy.control)
    )


def random_successes(config: WorldConfig, states: Sequence[SceneState]) -> int:
    """Successes of uniformly random controls; state i draws from generator (seed, i)."""
    return sum(
        rollout(UniformPolicy(np.random.default_rng([RANDOM_SEED, i])), config, state).success
        for i, state in enumerate(states)
    )


def supervisor_successes(config: WorldConfig, states: Sequence[SceneState]) -> int:
    """Successes of the scripted supervisor."""
    supervisor = ScriptedSupervisor(config)
    return sum(rollout(supervisor, config, state).success for state in states)


def compute_baselines(
    config: WorldConfig, states: Sequence[SceneState], *, version: str, label: str
) -> Baselines:
    """The three baselines on `states` (a real computation: no cache)."""
    n = len(states)
    constants = tuple(
        Baseline(
            "constant",
            constant_successes(config, states, np.array([rotation, extension])),
            n,
            (rotation, extension),
        )
        for rotation in GRID_ROTATION
        for extension in GRID_EXTENSION
    )
    best = max(constants, key=lambda c: c.successes)
    return Baselines(
        version,
        label,
        Baseline("supervisor", supervisor_successes(config, states), n),
        Baseline("best_constant", best.successes, n, best.control),
        Baseline("random", random_successes(config, states), n),
        constants,
        fingerprint(config, version, label),
    )


def packaged_path(version: str) -> Path:
    """Where the package ships the held-out baselines of `version` for the default world."""
    return Path(str(resources.files("lfd_study.learning").joinpath(_PACKAGED, f"{version}.json")))


def default_cache_dir() -> Path:
    """The per-user cache of baselines for worlds other than the default."""
    return Path.home() / ".cache" / "lfd-study" / "baselines"


def _cache_file(config: WorldConfig, version: str, cache_dir: Path | None) -> Path:
    key = fingerprint(config, version, "held-out")
    return (default_cache_dir() if cache_dir is None else cache_dir) / f"{version}-{key}.json"


def cached_baselines(
    config: WorldConfig | None = None,
    *,
    version: str = STATE_SET_VERSION,
    cache_dir: Path | None = None,
) -> Baselines | None:
    """The held-out baselines if already computed (packaged or cached), else `None`.

    For callers that must not spend minutes of physics (a web request, a report).
    """
    config = WorldConfig() if config is None else config
    key = fingerprint(config, version, "held-out")
    for path in (packaged_path(version), _cache_file(config, version, cache_dir)):
        cached = _read(path, key)
        if cached is not None:
            return cached
    return None


def held_out_baselines(
    config: WorldConfig | None = None,
    *,
    version: str = STATE_SET_VERSION,
    cache_dir: Path | None = None,
    recompute: bool = False,
) -> Baselines:
    """The baselines on the 30 held-out states of `version`, cached.

    Uses the packaged copy or the one in `cache_dir` (default `default_cache_dir()`)
    when its fingerprint matches; otherwise computes them and stores them in `cache_dir`.
    """
    config = WorldConfig() if config is None else config
    if not recompute:
        cached = cached_baselines(config, version=version, cache_dir=cache_dir)
        if cached is not None:
            return cached
    baselines = compute_baselines(
        config, held_out_states(config, version=version), version=version, label="held-out"
    )
    cache = _cache_file(config, version, cache_dir)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps(baselines.to_dict(), indent=1) + "\n")
    tmp.replace(cache)
    return baselines


def _read(path: Path, key: str) -> Baselines | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("format") != BASELINES_FORMAT or data.get("fingerprint") != key:
        return None
    return Baselines.from_dict(data)


BASELINE_STYLES = {
    "supervisor": ("supervisor", "tab:green", "--"),
    "best_constant": ("best constant", "tab:gray", ":"),
    "random": ("random", "tab:red", ":"),
}


def draw_baselines(ax: Any, summary: dict[str, Any]) -> None:
    """Horizontal lines of a `Baselines.summary()` on a matplotlib success axis."""
    for key, (label, colour, style) in BASELINE_STYLES.items():
        value = summary.get(key)
        if value is None:
            continue
        if key == "best_constant" and summary.get("best_constant_control") is not None:
            rotation, extension = summary["best_constant_control"]
            label = f"best constant ({rotation:+.1f}, {extension:+.1f})"
        ax.axhline(float(value), color=colour, ls=style, lw=1.2, label=f"{label} {value:.2f}")
