"""From an `AnalysisInput` to every number the report, the CSVs and the dashboard show.

One function, `compute_analysis`, so that the HTML report and the dashboard's Analysis tab
cannot disagree: both render the same `AnalysisResult` (`to_dict()` is its JSON form).
The unit of analysis is always the participant — frames and trials are averaged within a
participant first — because participants, not frames, are the independent samples.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfd_study.analysis.inputs import (
    CONDITIONS,
    AnalysisInput,
    Condition,
    ConsistencyFrame,
    FloatArray,
    GripperPath,
)
from lfd_study.analysis.mixed import MixedLogitResult, mixed_logit_by_demos
from lfd_study.analysis.paired import PairedComparison, compare_paired
from lfd_study.analysis.power import DEFAULT_TRIALS, PowerAnalysis, power_analysis
from lfd_study.analysis.statistics import (
    PearsonResult,
    Summary,
    holm_adjust,
    pearson,
    summarize,
)

#: Below this normalised magnitude a control's direction is noise (a stick at rest, a click
#: without a drag), so its angle is left out of the Fig. 7 angle scatter.
MIN_ANGLE_MAGNITUDE = 0.05

#: The composite NASA-TLX score: the unweighted mean of the subscales ("raw TLX"), the
#: common practice when the pairwise weighting step is skipped, as in short studies.
RAW_TLX_ITEM = "raw_tlx"
NASA_TLX = "nasa_tlx"


@dataclass(frozen=True)
class SuccessPoint:
    """Fig. 5 at one demonstration count: HC and RC over participants, and their test.

    `hc`/`rc` summarise every participant with a policy there; `paired` uses only those
    with both (the test needs pairs), and `holm_p_*` correct across demonstration counts.
    """

    n_demos: int
    hc: Summary
    rc: Summary
    paired: PairedComparison
    holm_p_t: float
    holm_p_wilcoxon: float


@dataclass(frozen=True)
class SurrogateLossTable:
    """Table I: surrogate loss of each participant's final policy, per degree of freedom."""

    translation_mm: PairedComparison
    rotation_rad: PairedComparison
    n_demos_hc: tuple[int, ...]
    n_demos_rc: tuple[int, ...]


@dataclass(frozen=True)
class ConsistencyResult:
    """Fig. 7: agreement of teleoperated and retroactive controls on the same frames."""

    n_frames: int
    rotation: PearsonResult
    translation: PearsonResult
    angle: PearsonResult
    n_angle_frames: int
    per_participant: tuple[tuple[str, PearsonResult, PearsonResult, PearsonResult], ...]


@dataclass(frozen=True)
class OverlayChoice:
    """Which initial state Fig. 1 overlays, and how many paths of each condition it has."""

    initial_state: str | None
    n_hc: int
    n_rc: int
    n_hg: int = 0


@dataclass(frozen=True)
class QuestionnaireItem:
    """One questionnaire item (or the raw-TLX composite) compared between conditions."""

    instrument: str
    item: str
    scale_min: float
    scale_max: float
    comparison: PairedComparison


@dataclass(frozen=True)
class AnalysisResult:
    """Every number of the report, for one study."""

    study: str
    participants: tuple[str, ...]
    excluded: tuple[str, ...]
    success: tuple[SuccessPoint, ...]
    mixed: tuple[MixedLogitResult, ...]
    power: PowerAnalysis | None
    surrogate_loss: SurrogateLossTable
    consistency: ConsistencyResult
    overlay: OverlayChoice
    questionnaire: tuple[QuestionnaireItem, ...]
    #: Why each excluded participant is left out (withdrawn, screened out, a protocol rule).
    exclusion_reasons: dict[str, str] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (NaN and ±inf become None), what the Analysis tab renders."""
        converted: dict[str, Any] = _jsonable(dataclasses.asdict(self))
        return converted


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _paired_values(
    values: Mapping[tuple[str, Condition], float],
) -> tuple[list[float], list[float], list[float], list[float]]:
    """(all HC, all RC, paired HC, paired RC), pairs in a stable participant order."""
    hc_all = [v for (p, c), v in sorted(values.items()) if c == "HC"]
    rc_all = [v for (p, c), v in sorted(values.items()) if c == "RC"]
    both = sorted({p for p, c in values if (p, "HC") in values and (p, "RC") in values})
    return hc_all, rc_all, [values[(p, "HC")] for p in both], [values[(p, "RC")] for p in both]


def _comparison(values: Mapping[tuple[str, Condition], float]) -> PairedComparison:
    """Summaries over everyone measured; tests over participants measured in both."""
    hc_all, rc_all, hc, rc = _paired_values(values)
    tests = compare_paired(hc, rc)
    return dataclasses.replace(tests, hc=summarize(hc_all), rc=summarize(rc_all))


def success_curve(data: AnalysisInput) -> tuple[SuccessPoint, ...]:
    """Fig. 5: mean ± SE success over participants at each demonstration count."""
    by_count: dict[int, dict[tuple[str, Condition], float]] = defaultdict(dict)
    for record in data.success:
        key = (record.participant, record.condition)
        if key in by_count[record.n_demos]:
            raise ValueError(
                f"two success records for {record.participant} {record.condition} "
                f"at {record.n_demos} demonstrations"
            )
        by_count[record.n_demos][key] = record.success_rate
    counts = sorted(by_count)
    comparisons = [_comparison(by_count[n]) for n in counts]
    holm_t = holm_adjust([c.paired_t.p_value for c in comparisons])
    holm_w = holm_adjust([c.wilcoxon.p_value for c in comparisons])
    return tuple(
        SuccessPoint(n, c.hc, c.rc, c, pt, pw)
        for n, c, pt, pw in zip(counts, comparisons, holm_t, holm_w, strict=True)
    )


def pilot_power(data: AnalysisInput, points: Sequence[SuccessPoint]) -> PowerAnalysis | None:
    """The power analysis with this study as the pilot: its largest demonstration count
    with at least two pairs (the paper's comparison is at 60), its observed effect and SD."""
    usable = [p for p in points if p.paired.difference.n >= 2]
    if not usable:
        return None
    point = usable[-1]
    difference = point.paired.difference
    trials = max((r.n_trials for r in data.success if r.n_demos == point.n_demos), default=0)
    return power_analysis(
        effect=difference.mean,
        sd_difference=difference.sd,
        p_hc=point.hc.mean,
        p_rc=point.rc.mean,
        trials=trials or DEFAULT_TRIALS,
        n_current=difference.n,
        source=f"pilot: study {data.study} at {point.n_demos} demonstrations",
    )


def surrogate_loss_table(data: AnalysisInput) -> SurrogateLossTable:
    """Table I from each participant's policy with the most demonstrations per condition.

    The paper reports the policies trained on all 60 demonstrations; taking each
    participant's largest dataset keeps a participant who stopped early in the table
    rather than silently dropping them (their `n_demos` is listed).
    """
    final: dict[tuple[str, Condition], tuple[int, float, float]] = {}
    for record in data.surrogate_loss:
        key = (record.participant, record.condition)
        if key not in final or record.n_demos > final[key][0]:
            final[key] = (record.n_demos, record.translation_mm, record.rotation_rad)
    translation = {k: v[1] for k, v in final.items()}
    rotation = {k: v[2] for k, v in final.items()}
    return SurrogateLossTable(
        translation_mm=_comparison(translation),
        rotation_rad=_comparison(rotation),
        n_demos_hc=tuple(v[0] for (_, c), v in sorted(final.items()) if c == "HC"),
        n_demos_rc=tuple(v[0] for (_, c), v in sorted(final.items()) if c == "RC"),
    )


def control_angle(rotation: FloatArray, extension: FloatArray) -> FloatArray:
    """Direction of a normalised control as a fraction of π, in (−1, 1].

    atan2(extension, rotation)/π: 0 is pure positive rotation, ±0.5 pure extension or
    retraction. The paper's Fig. 7 plots this "normalised angle" for teleoperation against
    retroactive labels; it is circular, so values near ±1 are neighbours.
    """
    return np.arctan2(extension, rotation) / math.pi


def _consistency_arrays(frames: Iterable[ConsistencyFrame]) -> dict[str, FloatArray]:
    rows = list(frames)
    return {
        "teleop_rotation": np.array([f.teleop_rotation for f in rows], dtype=np.float64),
        "teleop_extension": np.array([f.teleop_extension for f in rows], dtype=np.float64),
        "retro_rotation": np.array([f.retro_rotation for f in rows], dtype=np.float64),
        "retro_extension": np.array([f.retro_extension for f in rows], dtype=np.float64),
    }


def angle_pairs(frames: Iterable[ConsistencyFrame]) -> tuple[FloatArray, FloatArray]:
    """(teleop angle, retroactive angle) of the frames where both controls have a direction."""
    a = _consistency_arrays(frames)
    teleop_mag = np.hypot(a["teleop_rotation"], a["teleop_extension"])
    retro_mag = np.hypot(a["retro_rotation"], a["retro_extension"])
    keep = (teleop_mag >= MIN_ANGLE_MAGNITUDE) & (retro_mag >= MIN_ANGLE_MAGNITUDE)
    return (
        control_angle(a["teleop_rotation"][keep], a["teleop_extension"][keep]),
        control_angle(a["retro_rotation"][keep], a["retro_extension"][keep]),
    )


def _consistency_correlations(
    frames: list[ConsistencyFrame],
) -> tuple[PearsonResult, PearsonResult, PearsonResult, int]:
    a = _consistency_arrays(frames)
    teleop_angle, retro_angle = angle_pairs(frames)
    return (
        pearson(a["teleop_rotation"], a["retro_rotation"]),
        pearson(a["teleop_extension"], a["retro_extension"]),
        pearson(teleop_angle, retro_angle),
        int(teleop_angle.size),
    )


def consistency(data: AnalysisInput) -> ConsistencyResult:
    """Pearson r of teleoperated vs retroactive control, overall (all frames pooled, as the
    paper reports 0.60 rotation / 0.22 translation) and per participant."""
    frames = list(data.consistency)
    rotation, translation, angle, n_angle = _consistency_correlations(frames)
    by_participant: dict[str, list[ConsistencyFrame]] = defaultdict(list)
    for frame in frames:
        by_participant[frame.participant].append(frame)
    per = []
    for code, rows in sorted(by_participant.items()):
        p_rotation, p_translation, p_angle, _ = _consistency_correlations(rows)
        per.append((code, p_rotation, p_translation, p_angle))
    return ConsistencyResult(len(frames), rotation, translation, angle, n_angle, tuple(per))


def choose_overlay_state(paths: Iterable[GripperPath]) -> OverlayChoice:
    """The initial state whose paths Fig. 1 overlays (see `choose_overlay_key`)."""
    return choose_overlay_key((p.initial_state, p.condition) for p in paths)


def choose_overlay_key(trajectories: Iterable[tuple[str, Condition]]) -> OverlayChoice:
    """The initial state with the most paths of the rarer condition (ties: most paths,
    then the smallest key, so the choice is deterministic).

    Fig. 1 contrasts where HC and RC take the robot from the *same* start, so a state with
    both conditions beats a state with many paths of one. Takes (state, condition) pairs
    so the loader can choose before it reads any steps. A three-arm study's HG paths
    count as a third condition: the rarest of the conditions the study has decides.
    """
    counts: dict[str, dict[Condition, int]] = defaultdict(lambda: {"HC": 0, "RC": 0, "HG": 0})
    present: set[Condition] = {"HC", "RC"}
    for state, condition in trajectories:
        counts[state][condition] += 1
        present.add(condition)
    if not counts:
        return OverlayChoice(None, 0, 0)
    best = min(
        counts,
        key=lambda s: (-min(counts[s][c] for c in present), -sum(counts[s].values()), s),
    )
    return OverlayChoice(best, counts[best]["HC"], counts[best]["RC"], counts[best]["HG"])


def questionnaire_items(data: AnalysisInput) -> tuple[QuestionnaireItem, ...]:
    """Per item (and the raw-TLX composite), each condition's mean ± SE and paired tests."""
    values: dict[tuple[str, str], dict[tuple[str, Condition], float]] = defaultdict(dict)
    scales: dict[tuple[str, str], tuple[float, float]] = {}
    for answer in data.questionnaire:
        key = (answer.instrument, answer.item)
        values[key][(answer.participant, answer.condition)] = answer.value
        scales[key] = (answer.scale_min, answer.scale_max)
    tlx_items = [key for key in values if key[0] == NASA_TLX]
    if tlx_items:
        composite: dict[tuple[str, Condition], float] = {}
        for participant in data.participants:
            for condition in CONDITIONS:
                scores = [values[k].get((participant, condition)) for k in tlx_items]
                if scores and all(s is not None for s in scores):
                    composite[(participant, condition)] = float(
                        np.mean([s for s in scores if s is not None])
                    )
        low = min(scales[k][0] for k in tlx_items)
        high = max(scales[k][1] for k in tlx_items)
        values[(NASA_TLX, RAW_TLX_ITEM)] = composite
        scales[(NASA_TLX, RAW_TLX_ITEM)] = (low, high)
    return tuple(
        QuestionnaireItem(instrument, item, *scales[(instrument, item)], _comparison(v))
        for (instrument, item), v in sorted(values.items())
    )


def compute_analysis(data: AnalysisInput) -> AnalysisResult:
    """Every number of the report for `data`."""
    success = success_curve(data)
    return AnalysisResult(
        study=data.study,
        participants=data.participants,
        excluded=data.excluded,
        success=success,
        mixed=mixed_logit_by_demos(data.trials),
        power=pilot_power(data, success),
        surrogate_loss=surrogate_loss_table(data),
        consistency=consistency(data),
        overlay=choose_overlay_state(data.gripper_paths),
        questionnaire=questionnaire_items(data),
        exclusion_reasons=dict(data.exclusion_reasons),
    )
