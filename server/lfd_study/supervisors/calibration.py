"""Fit the synthetic participants' models to a consistency study, and simulate one.

A consistency study (`study_protocols/laskey2017_consistency.yaml`) has each participant
teleoperate demonstrations and then relabel those same frames retroactively. With the
scripted supervisor as the intent π(x) of every stored state, both models of
`participants` have a likelihood:

* teleoperation, per axis: u_t − π(x_{t−d}) ~ N(0, σ²);
* relabelling, per axis: ũ_t − π(x_{t−l}) ~ N(0, σ²·(1 + κ·near(x_t))²).

A command or label at ±1 is censored (the interface clipped it), so it contributes
P(π + ε beyond the bound), not a density: a Tobit likelihood, without which the clip would
read as less noise. Delay d and lag l are integers, chosen by profile likelihood over
0…`MAX_STEPS`; σ (and κ) by maximum likelihood given them. Heterogeneity: each
participant's SDs are refitted at the pooled d, l, κ, and `spread` is the SD of their log
ratios to the pooled SDs.

For data of real people the model is misspecified (their intent is not the scripted
supervisor), so `calibrate` also simulates a consistency study with the fitted parameters
and reports its Pearson pair next to the observed one: a predictive check, not a proof.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import optimize, special

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Policy, label_episode, rollout
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.noisy_policy import NoisyPolicy
from lfd_study.supervisors.participants import (
    ParticipantParams,
    RelabelModel,
    RelabelParams,
    TeleopModel,
    TeleopParams,
    near_contact,
)

FloatArray = npt.NDArray[np.float64]

MAX_STEPS = 6
BOUND = 1.0 - 1e-9
LOG_SD_RANGE = (math.log(1e-3), math.log(20.0))


@dataclass(frozen=True)
class ConsistencyTrajectory:
    """One teleoperated demonstration and its retroactive relabelling, frame by frame.

    `states[t]` is the state in which `teleop[t]` was commanded and which the replay showed
    for `relabel[t]` (NaN where the frame got no label). `intended` holds the supervisor's
    label of each state, filled in by `with_intent` (it is what the fit measures against).
    """

    participant: str
    states: tuple[SceneState, ...]
    teleop: FloatArray
    relabel: FloatArray
    intended: FloatArray | None = None

    def __post_init__(self) -> None:
        n = len(self.states)
        for name in ("teleop", "relabel"):
            if getattr(self, name).shape != (n, 2):
                raise ValueError(f"{name} must have shape ({n}, 2)")

    def with_intent(self, supervisor: Policy) -> ConsistencyTrajectory:
        intended = np.array(label_episode(supervisor, self.states)).reshape(-1, 2)
        return ConsistencyTrajectory(
            self.participant, self.states, self.teleop, self.relabel, intended
        )


def _shifted(intended: FloatArray, steps: int, fill: FloatArray | None) -> FloatArray:
    """intended[t − steps]; before t = steps, `fill` (rest) or the first row (replay)."""
    if steps == 0:
        return intended
    head = np.repeat(intended[:1] if fill is None else fill[None], steps, axis=0)
    return np.concatenate([head, intended[:-steps]])[: len(intended)]


def _censored_loglik(observed: FloatArray, target: FloatArray, sd: FloatArray) -> float:
    """Σ log-likelihood of observed = clip(target + N(0, sd²)) on one axis."""
    upper = observed >= BOUND
    lower = observed <= -BOUND
    inside = ~(upper | lower)
    z = (observed[inside] - target[inside]) / sd[inside]
    total = float(np.sum(-0.5 * z * z - np.log(sd[inside]) - 0.5 * math.log(2 * math.pi)))
    total += float(np.sum(special.log_ndtr((target[upper] - 1.0) / sd[upper])))
    total += float(np.sum(special.log_ndtr((-1.0 - target[lower]) / sd[lower])))
    return total


def _fit_sd(observed: FloatArray, target: FloatArray, scale: FloatArray) -> tuple[float, float]:
    """(σ, log-likelihood) maximising the censored likelihood with SD σ·scale."""

    def negative(log_sd: float) -> float:
        return -_censored_loglik(observed, target, math.exp(log_sd) * scale)

    best = optimize.minimize_scalar(negative, bounds=LOG_SD_RANGE, method="bounded")
    return math.exp(float(best.x)), -float(best.fun)


@dataclass(frozen=True)
class _Frames:
    """The pooled frames of some trajectories, at a given delay and lag."""

    teleop: FloatArray
    teleop_target: FloatArray
    relabel: FloatArray
    relabel_target: FloatArray
    near: FloatArray


def _frames(
    trajectories: Sequence[ConsistencyTrajectory], near: Sequence[FloatArray], delay: int, lag: int
) -> _Frames:
    parts: dict[str, list[FloatArray]] = {k: [] for k in _Frames.__dataclass_fields__}
    for tr, nr in zip(trajectories, near, strict=True):
        if tr.intended is None:
            raise ValueError("call with_intent first: the fit needs the intended controls")
        labelled = ~np.isnan(tr.relabel[:, 0])
        parts["teleop"].append(tr.teleop)
        parts["teleop_target"].append(_shifted(tr.intended, delay, np.zeros(2)))
        parts["relabel"].append(tr.relabel[labelled])
        parts["relabel_target"].append(_shifted(tr.intended, lag, None)[labelled])
        parts["near"].append(nr[labelled])
    return _Frames(**{k: np.concatenate(v) for k, v in parts.items()})


def _fit_teleop(frames: _Frames) -> tuple[FloatArray, float]:
    ones = np.ones(len(frames.teleop))
    fits = [_fit_sd(frames.teleop[:, a], frames.teleop_target[:, a], ones) for a in (0, 1)]
    return np.array([f[0] for f in fits]), sum(f[1] for f in fits)


def _fit_relabel(frames: _Frames, gain: float | None) -> tuple[FloatArray, float, float]:
    """(σ per axis, κ, log-likelihood); κ fitted unless given."""

    def at(k: float) -> tuple[FloatArray, float]:
        scale = 1.0 + k * frames.near
        fits = [_fit_sd(frames.relabel[:, a], frames.relabel_target[:, a], scale) for a in (0, 1)]
        return np.array([f[0] for f in fits]), sum(f[1] for f in fits)

    if gain is None:
        best = optimize.minimize_scalar(
            lambda k: -at(k)[1], bounds=(0.0, 10.0), method="bounded", options={"xatol": 1e-3}
        )
        gain = float(best.x)
    sd, loglik = at(gain)
    return sd, gain, loglik


@dataclass(frozen=True)
class Calibration:
    """The fitted population, per-participant SDs, and the fit's sizes."""

    params: ParticipantParams
    per_participant: dict[str, ParticipantParams]
    n_trajectories: int
    n_teleop_frames: int
    n_relabel_frames: int


def calibrate(
    trajectories: Sequence[ConsistencyTrajectory],
    config: WorldConfig,
    supervisor: Policy,
    *,
    max_steps: int = MAX_STEPS,
) -> Calibration:
    """Fit `ParticipantParams` to a consistency study (see the module docstring)."""
    if not trajectories:
        raise ValueError("no consistency trajectories to calibrate on")
    with_intent = [t if t.intended is not None else t.with_intent(supervisor) for t in trajectories]
    near = [np.array([near_contact(s, config) for s in t.states]) for t in with_intent]
    n_frames = sum(len(t.states) for t in with_intent)
    n_labelled = sum(int(np.sum(~np.isnan(t.relabel[:, 0]))) for t in with_intent)
    delay = max(
        range(max_steps + 1), key=lambda d: _fit_teleop(_frames(with_intent, near, d, 0))[1]
    )
    lag = max(
        range(max_steps + 1),
        key=lambda lag: _fit_relabel(_frames(with_intent, near, delay, lag), None)[2],
    )
    pooled = _frames(with_intent, near, delay, lag)
    teleop_sd, _ = _fit_teleop(pooled)
    relabel_sd, gain, _ = _fit_relabel(pooled, None)
    missing = 1.0 - n_labelled / n_frames if n_frames else 0.0

    def params_of(t_sd: FloatArray, r_sd: FloatArray, spread: float) -> ParticipantParams:
        return ParticipantParams(
            TeleopParams(float(t_sd[0]), float(t_sd[1]), delay),
            RelabelParams(float(r_sd[0]), float(r_sd[1]), gain, lag, missing),
            spread,
        )

    per: dict[str, ParticipantParams] = {}
    ratios: list[FloatArray] = []
    for code in sorted({t.participant for t in with_intent}):
        chosen = [i for i, t in enumerate(with_intent) if t.participant == code]
        frames = _frames([with_intent[i] for i in chosen], [near[i] for i in chosen], delay, lag)
        t_sd, _ = _fit_teleop(frames)
        r_sd, _, _ = _fit_relabel(frames, gain)
        per[code] = params_of(t_sd, r_sd, 0.0)
        ratios.append(np.log(np.concatenate([t_sd / teleop_sd, r_sd / relabel_sd])))
    spread = float(np.std(np.concatenate(ratios), ddof=1)) if len(ratios) > 1 else 0.0
    return Calibration(
        params_of(teleop_sd, relabel_sd, spread), per, len(with_intent), n_frames, n_labelled
    )


def simulate_consistency(
    config: WorldConfig,
    supervisor: Policy,
    population: ParticipantParams,
    initial_states: Sequence[Sequence[SceneState]],
    rng: np.random.Generator,
) -> list[ConsistencyTrajectory]:
    """A consistency study: participant i teleoperates from each of `initial_states[i]`
    and relabels those demonstrations (intended controls are kept on the result)."""
    out: list[ConsistencyTrajectory] = []
    for i, starts in enumerate(initial_states):
        person = population.draw(rng)
        hand = NoisyPolicy(supervisor, TeleopModel(person.teleop, rng))
        relabel = RelabelModel(person.relabel, config, rng)
        for start in starts:
            result = rollout(hand, config, start)
            states = result.visited
            intended = hand.intended
            labels = relabel.label(states, intended)
            relabelled = np.array([[np.nan, np.nan] if u is None else u for u in labels])
            out.append(
                ConsistencyTrajectory(
                    f"S{i + 1:02d}",
                    states,
                    np.array(result.controls).reshape(-1, 2),
                    relabelled.reshape(-1, 2),
                    np.array(intended).reshape(-1, 2),
                )
            )
    return out


def consistency_pearson(trajectories: Sequence[ConsistencyTrajectory]) -> tuple[float, float]:
    """Pooled Pearson r of teleoperated vs relabelled control: (rotation, translation)."""
    teleop = np.concatenate([t.teleop for t in trajectories])
    relabel = np.concatenate([t.relabel for t in trajectories])
    keep = ~np.isnan(relabel[:, 0])
    r = [float(np.corrcoef(teleop[keep, a], relabel[keep, a])[0, 1]) for a in (0, 1)]
    return r[0], r[1]


def label_bias(trajectories: Sequence[ConsistencyTrajectory]) -> tuple[float, float]:
    """Mean (relabel − intended) per axis: what the interface's clip costs the labels."""
    diffs = []
    for t in trajectories:
        if t.intended is None:
            raise ValueError("label_bias needs the intended controls")
        keep = ~np.isnan(t.relabel[:, 0])
        diffs.append(t.relabel[keep] - t.intended[keep])
    mean = np.concatenate(diffs).mean(axis=0)
    return float(mean[0]), float(mean[1])
