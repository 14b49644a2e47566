"""Generated `AnalysisInput`s with known structure, for tests and for developing the
dashboard's Analysis tab before a real study exists.

The generator is seeded and draws everything from the one `np.random.Generator` it is
given; its parameters (true effects, noise) are arguments so a test can build data whose
answer it knows, e.g. identical HC and RC at the first demonstration count, as in a study
where both conditions start from the same teleoperated demonstrations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lfd_study.analysis.inputs import (
    CONDITIONS,
    AnalysisInput,
    Condition,
    ConsistencyFrame,
    ControlScale,
    GripperPath,
    QuestionnaireAnswer,
    SuccessRecord,
    SurrogateLossRecord,
    TrialOutcome,
)

NASA_TLX_ITEMS = ("mental", "physical", "temporal", "performance", "effort", "frustration")


@dataclass(frozen=True)
class SyntheticStudy:
    """Knobs of a generated study (defaults echo the paper's pilot: 10 people, 20/40/60)."""

    n_participants: int = 10
    demo_counts: tuple[int, ...] = (20, 40, 60)
    n_trials: int = 30
    hc_final_success: float = 0.6
    rc_final_success: float = 0.4
    consistency_participants: int = 5
    frames_per_participant: int = 60
    retro_noise: float = 0.5
    n_initial_states: int = 3
    paths_per_condition: int = 4
    withdrawn: int = 1


def generate(
    spec: SyntheticStudy, rng: np.random.Generator, study: str = "synthetic"
) -> AnalysisInput:
    """An `AnalysisInput` drawn from `spec` (the first demo count is shared by HC and RC)."""
    codes = tuple(f"P{i + 1:02d}" for i in range(spec.n_participants))
    success: list[SuccessRecord] = []
    for code in codes:
        ability = rng.normal(0.0, 0.08)
        first = rng.binomial(spec.n_trials, 0.3) / spec.n_trials
        for index, n_demos in enumerate(spec.demo_counts):
            if index == 0:
                rates = {"HC": first, "RC": first}
            else:
                frac = index / max(1, len(spec.demo_counts) - 1)
                rates = {}
                for condition, final in (
                    ("HC", spec.hc_final_success),
                    ("RC", spec.rc_final_success),
                ):
                    p = float(np.clip(0.3 + frac * (final - 0.3) + ability, 0.0, 1.0))
                    rates[condition] = rng.binomial(spec.n_trials, p) / spec.n_trials
            for condition in CONDITIONS:
                success.append(
                    SuccessRecord(code, condition, n_demos, rates[condition], spec.n_trials)
                )
    scale = ControlScale()
    losses: list[SurrogateLossRecord] = []
    loss_means: tuple[tuple[Condition, float, float], ...] = (
        ("HC", 0.21, 0.34),
        ("RC", 0.34, 0.53),
    )
    for code in codes:
        for condition, mean_ext, mean_rot in loss_means:
            losses.append(
                SurrogateLossRecord.from_normalised(
                    code,
                    condition,
                    extension_error=abs(rng.normal(mean_ext, 0.05)),
                    rotation_error=abs(rng.normal(mean_rot, 0.08)),
                    scale=scale,
                    n_demos=spec.demo_counts[-1],
                )
            )
    frames = []
    for code in codes[: spec.consistency_participants]:
        teleop = rng.uniform(-1.0, 1.0, (spec.frames_per_participant, 2))
        retro = np.clip(teleop + rng.normal(0.0, spec.retro_noise, teleop.shape), -1.0, 1.0)
        for t in range(spec.frames_per_participant):
            frames.append(
                ConsistencyFrame(
                    code,
                    f"{code}-c{t // 20}",
                    t % 20,
                    float(teleop[t, 0]),
                    float(teleop[t, 1]),
                    float(retro[t, 0]),
                    float(retro[t, 1]),
                )
            )
    paths: list[GripperPath] = []
    spreads: tuple[tuple[Condition, float], ...] = (("HC", 0.01), ("RC", 0.05))
    for state in range(spec.n_initial_states):
        for condition, spread in spreads:
            for k in range(spec.paths_per_condition):
                code = codes[(state + k) % len(codes)]
                heading = rng.normal(0.0, spread * 10, 60).cumsum() * 0.1
                steps = np.stack([np.sin(heading), np.cos(heading)], axis=1)
                xy = np.array([60.0, 25.0]) + np.cumsum(steps, axis=0)
                paths.append(
                    GripperPath(code, condition, f"s{state}-{condition}-{k}", f"state-{state}", xy)
                )
    answers: list[QuestionnaireAnswer] = []
    loads: tuple[tuple[Condition, float], ...] = (("HC", 40.0), ("RC", 55.0))
    for code in codes:
        for condition, load in loads:
            for item in NASA_TLX_ITEMS:
                value = float(np.clip(round(rng.normal(load, 12.0)), 0, 100))
                answers.append(QuestionnaireAnswer(code, condition, "nasa_tlx", item, value))
            likert = float(np.clip(round(rng.normal(5.0 if condition == "HC" else 4.0, 1.0)), 1, 7))
            answers.append(
                QuestionnaireAnswer(code, condition, "likert", "felt_in_control", likert, 1.0, 7.0)
            )
    withdrawn = tuple(f"W{i + 1:02d}" for i in range(spec.withdrawn))
    # Drawn last, so that every number above is what it was before trials were generated.
    trials = _trials(success, spec.demo_counts[0], rng)
    return AnalysisInput(
        study=study,
        participants=codes,
        success=tuple(success),
        trials=trials,
        surrogate_loss=tuple(losses),
        consistency=tuple(frames),
        gripper_paths=tuple(paths),
        questionnaire=tuple(answers),
        excluded=withdrawn,
        control_scale=scale,
    )


def _trials(
    success: list[SuccessRecord], shared_demos: int, rng: np.random.Generator
) -> tuple[TrialOutcome, ...]:
    """Trial outcomes that add up to each record's rate: random states succeed, except at
    the shared first demonstration count, where RC's trials are HC's (the same policy)."""
    shared: dict[str, list[bool]] = {}
    trials: list[TrialOutcome] = []
    for record in success:
        k = round(record.success_rate * record.n_trials)
        if record.n_demos == shared_demos and record.participant in shared:
            outcomes = shared[record.participant]
        else:
            outcomes = [False] * record.n_trials
            for state in rng.permutation(record.n_trials)[:k]:
                outcomes[int(state)] = True
            if record.n_demos == shared_demos:
                shared[record.participant] = outcomes
        trials += [
            TrialOutcome(record.participant, record.condition, record.n_demos, state, ok)
            for state, ok in enumerate(outcomes)
        ]
    return tuple(trials)
