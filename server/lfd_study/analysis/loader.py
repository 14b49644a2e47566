"""Read a stored study into an `AnalysisInput` — the only analysis module that knows the
store's tables.

Rules it applies, so the computation never has to:
- Withdrawn participants are excluded from every measure (their data stays stored, and
  the report lists their codes). Paused or unfinished participants are analysed with
  what they have, since an incomplete participant is still a real participant.
- Only *kept* trajectories count (those that filled their slot: not redone, not crashed).
- A label's current value is its highest revision (edits append revisions).
- Physical units and item scales come from the protocol *as run* (the study's snapshot),
  not from today's defaults.
- Gripper paths are read only for the initial state Fig. 1 overlays: a study holds tens of
  thousands of steps and the report needs a few dozen paths.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import Integer, func, select
from sqlalchemy.orm import Session

from lfd_study.analysis.compute import choose_overlay_key
from lfd_study.analysis.covariates_loader import (
    intervention_records,
    label_delays,
    latency_samples,
)
from lfd_study.analysis.exclusions import participants_with_reasons
from lfd_study.analysis.inputs import (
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
from lfd_study.db import models as m

log = logging.getLogger(__name__)

#: Where a policy's held-out surrogate loss is read from in `Policy.training_metrics`.
#: Physical units are preferred; normalised mean absolute errors are converted.
SURROGATE_METRICS_KEY = "holdout_surrogate"

_TLX_SCALE = (0.0, 100.0)
_LIKERT_SCALE = (1.0, 7.0)


class StudyNotFoundError(LookupError):
    """No study with the requested id."""


def _condition(text: str) -> Condition | None:
    """HC or RC: the paper's pair, which the HC-vs-RC measures (trials, Table I) read."""
    upper = text.upper()
    if upper == "HC":
        return "HC"
    if upper == "RC":
        return "RC"
    return None


def _any_condition(text: str) -> Condition | None:
    """HC, RC or HG (what success curves and paths are drawn for)."""
    return "HG" if text.upper() == "HG" else _condition(text)


def _protocol_facts(
    snapshot: Mapping[str, Any],
) -> tuple[ControlScale, dict[str, Condition], dict[str, tuple[float, float]], str | None]:
    """(control scale, block id → condition, item id → scale, evaluation set) from a snapshot.

    Falls back to the paper's defaults (and the generic TLX/Likert scales) when a snapshot
    cannot be parsed by today's protocol model, so that an old study still gets a report.
    """
    # Imported here: pydantic protocol models are needed only when a study is loaded.
    from lfd_study.study.protocol import (
        Block,
        QuestionnairePhase,
        protocol_from_snapshot,
    )

    try:
        protocol = protocol_from_snapshot(dict(snapshot))
    except ValueError as exc:
        log.warning("protocol snapshot not readable (%s); using default scales", exc)
        return ControlScale(), {}, {}, None
    bounds = protocol.settings.control_bounds
    scale = ControlScale(rotation_deg=bounds.rotation_deg, extension_cm=bounds.extension_cm)
    blocks: dict[str, Condition] = {}
    items: dict[str, tuple[float, float]] = {}
    for leaf, block in protocol.leaves():
        if isinstance(block, Block) and block.condition is not None:
            condition = _condition(block.condition)
            if condition is not None:
                blocks[block.id] = condition
        if isinstance(leaf, QuestionnairePhase):
            for item in leaf.scale_items():
                if item.type != "text":
                    items[item.id] = (float(item.min), float(item.max))
    return scale, blocks, items, protocol.settings.evaluation_set


def participants_of(session: Session, study_id: int) -> tuple[dict[int, str], tuple[str, ...]]:
    """(included id → code, excluded codes): `exclusions` decides who and why."""
    included, excluded = participants_with_reasons(session, study_id)
    return included, tuple(excluded)


def _success(
    session: Session, codes: Mapping[int, str], evaluation_set: str | None
) -> list[SuccessRecord]:
    query = (
        select(
            m.Policy.participant_id,
            m.Policy.condition,
            m.Policy.n_demos,
            m.Evaluation.evaluation_set,
            func.count(m.Evaluation.id),
            func.sum(m.Evaluation.success.cast(Integer)),
        )
        .join(m.Evaluation, m.Evaluation.policy_id == m.Policy.id)
        .where(m.Policy.participant_id.in_(list(codes)))
        .group_by(
            m.Policy.participant_id,
            m.Policy.condition,
            m.Policy.n_demos,
            m.Evaluation.evaluation_set,
        )
    )
    if evaluation_set is not None:
        query = query.where(m.Evaluation.evaluation_set == evaluation_set)
    records = []
    for pid, condition_text, n_demos, _set, n, successes in session.execute(query).all():
        condition = _any_condition(condition_text)
        if condition is None or not n:
            continue
        records.append(
            SuccessRecord(codes[pid], condition, int(n_demos), int(successes or 0) / int(n), int(n))
        )
    return sorted(records, key=lambda r: (r.participant, r.condition, r.n_demos))


def _trials(
    session: Session, codes: Mapping[int, str], evaluation_set: str | None
) -> list[TrialOutcome]:
    """Every held-out trial of every policy (the mixed-effects model's rows)."""
    query = (
        select(
            m.Policy.participant_id,
            m.Policy.condition,
            m.Policy.n_demos,
            m.Evaluation.state_index,
            m.Evaluation.success,
        )
        .join(m.Evaluation, m.Evaluation.policy_id == m.Policy.id)
        .where(m.Policy.participant_id.in_(list(codes)))
    )
    if evaluation_set is not None:
        query = query.where(m.Evaluation.evaluation_set == evaluation_set)
    trials = []
    for pid, condition_text, n_demos, state, success in session.execute(query).all():
        condition = _condition(condition_text)
        if condition is not None:
            trials.append(
                TrialOutcome(codes[pid], condition, int(n_demos), int(state), bool(success))
            )
    return sorted(trials, key=lambda r: (r.participant, r.condition, r.n_demos, r.state))


def surrogate_from_metrics(
    metrics: Mapping[str, Any], scale: ControlScale
) -> tuple[float, float] | None:
    """(translation mm, rotation rad) from a policy's training metrics, if recorded.

    Accepts `{"translation_mm", "rotation_rad"}` or normalised mean absolute errors
    `{"extension", "rotation"}` under `SURROGATE_METRICS_KEY`.
    """
    entry = metrics.get(SURROGATE_METRICS_KEY)
    if not isinstance(entry, Mapping):
        return None
    try:
        if "translation_mm" in entry and "rotation_rad" in entry:
            return float(entry["translation_mm"]), float(entry["rotation_rad"])
        if "extension" in entry and "rotation" in entry:
            return (
                float(entry["extension"]) * scale.extension_mm,
                float(entry["rotation"]) * scale.rotation_rad,
            )
    except (TypeError, ValueError):
        return None
    return None


def _surrogate(
    session: Session, codes: Mapping[int, str], scale: ControlScale
) -> list[SurrogateLossRecord]:
    rows = session.execute(
        select(
            m.Policy.participant_id, m.Policy.condition, m.Policy.n_demos, m.Policy.training_metrics
        )
        .where(m.Policy.participant_id.in_(list(codes)))
        .order_by(m.Policy.participant_id, m.Policy.condition, m.Policy.n_demos)
    ).all()
    records = []
    for pid, condition_text, n_demos, metrics in rows:
        condition = _condition(condition_text)
        loss = surrogate_from_metrics(metrics or {}, scale)
        if condition is None or loss is None:
            continue
        records.append(SurrogateLossRecord(codes[pid], condition, loss[0], loss[1], int(n_demos)))
    return records


def latest_labels(
    session: Session, trajectory_ids: Sequence[int]
) -> dict[tuple[int, int], tuple[float, float]]:
    """(trajectory, t) → (rotation, extension) of each frame's latest label revision."""
    latest = (
        select(m.Label.trajectory_id, m.Label.t, func.max(m.Label.revision).label("revision"))
        .where(m.Label.trajectory_id.in_(list(trajectory_ids)))
        .group_by(m.Label.trajectory_id, m.Label.t)
        .subquery()
    )
    rows = session.execute(
        select(m.Label.trajectory_id, m.Label.t, m.Label.rotation, m.Label.extension).join(
            latest,
            (m.Label.trajectory_id == latest.c.trajectory_id)
            & (m.Label.t == latest.c.t)
            & (m.Label.revision == latest.c.revision),
        )
    ).all()
    return {(int(tid), int(t)): (float(r), float(e)) for tid, t, r, e in rows}


def _consistency(session: Session, codes: Mapping[int, str]) -> list[ConsistencyFrame]:
    """Each retroactive label (latest revision) paired with the teleoperated control at the
    same step of the demonstration it relabels."""
    kinds = (m.TrajectoryKind.CONSISTENCY_RELABEL, m.TrajectoryKind.CONSISTENCY_TELEOP)
    trajectories = session.execute(
        select(
            m.Trajectory.id, m.Trajectory.participant_id, m.Trajectory.source_trajectory_id
        ).where(m.Trajectory.participant_id.in_(list(codes)), m.Trajectory.kind.in_(kinds))
    ).all()
    if not trajectories:
        return []
    source_of = {tid: (source or tid) for tid, _, source in trajectories}
    owner = {tid: pid for tid, pid, _ in trajectories}
    labels = latest_labels(session, list(source_of))
    delays = label_delays(session, list(source_of))
    steps = {
        (tid, t): (rotation, extension)
        for tid, t, rotation, extension in session.execute(
            select(
                m.Step.trajectory_id, m.Step.t, m.Step.control_rotation, m.Step.control_extension
            ).where(
                m.Step.trajectory_id.in_(set(source_of.values())),
                m.Step.driver == m.Driver.HUMAN,
            )
        ).all()
    }
    frames = []
    for (tid, t), (rotation, extension) in labels.items():
        teleop = steps.get((source_of[tid], t))
        if teleop is None:
            continue
        frames.append(
            ConsistencyFrame(
                codes[owner[tid]],
                str(source_of[tid]),
                int(t),
                float(teleop[0]),
                float(teleop[1]),
                float(rotation),
                float(extension),
                delays.get((tid, t)),
            )
        )
    return sorted(frames, key=lambda f: (f.participant, f.trajectory, f.t))


def _state_key(seed: int, initial_state: str) -> str:
    digest = hashlib.sha256(initial_state.encode("utf-8")).hexdigest()[:8]
    return f"{seed}-{digest}"


def _gripper_paths(session: Session, codes: Mapping[int, str]) -> list[GripperPath]:
    kinds: dict[m.TrajectoryKind, Condition] = {
        m.TrajectoryKind.HC_DEMO: "HC",
        m.TrajectoryKind.RC_ROLLOUT: "RC",
        m.TrajectoryKind.HG_ROLLOUT: "HG",
    }
    rows = session.execute(
        select(
            m.Trajectory.id,
            m.Trajectory.participant_id,
            m.Trajectory.kind,
            m.Trajectory.initial_state_seed,
            m.Trajectory.initial_state,
            m.Trajectory.success,
        ).where(
            m.Trajectory.participant_id.in_(list(codes)),
            m.Trajectory.kind.in_(list(kinds)),
            m.Trajectory.kept.is_(True),
        )
    ).all()
    described: list[tuple[int, int, Condition, str, bool | None]] = []
    for tid, pid, kind, seed, initial_state, success in rows:
        condition = kinds[kind]
        described.append((tid, pid, condition, _state_key(seed, initial_state), success))
    choice = choose_overlay_key((key, condition) for _, _, condition, key, _ in described)
    chosen = [d for d in described if d[3] == choice.initial_state]
    if not chosen:
        return []
    positions: dict[int, list[tuple[int, tuple[float, float]]]] = defaultdict(list)
    for tid, t, state in session.execute(
        select(m.Step.trajectory_id, m.Step.t, m.Step.state).where(
            m.Step.trajectory_id.in_([d[0] for d in chosen])
        )
    ).all():
        positions[tid].append((int(t), _gripper_xy(state)))
    paths = []
    for tid, pid, condition, key, success in chosen:
        ordered = [xy for _, xy in sorted(positions.get(tid, []))]
        if ordered:
            xy = np.asarray(ordered, dtype=np.float64)
            paths.append(GripperPath(codes[pid], condition, str(tid), key, xy, success))
    return sorted(paths, key=lambda p: (p.condition, p.participant, int(p.trajectory)))


def _gripper_xy(state_json: str) -> tuple[float, float]:
    """The gripper tip of a stored `SceneState` (read as JSON: only one field is needed)."""
    data = json.loads(state_json)
    x, y = data["robot"]["gripper_position"]
    return float(x), float(y)


def _questionnaire(
    session: Session,
    codes: Mapping[int, str],
    block_conditions: Mapping[str, Condition],
    item_scales: Mapping[str, tuple[float, float]],
) -> list[QuestionnaireAnswer]:
    """Numeric answers given inside a condition's block (those are the per-condition ones)."""
    rows = session.execute(
        select(
            m.QuestionnaireAnswer.participant_id,
            m.QuestionnaireAnswer.block_id,
            m.QuestionnaireAnswer.questionnaire,
            m.QuestionnaireAnswer.item_id,
            m.QuestionnaireAnswer.value,
        ).where(
            m.QuestionnaireAnswer.participant_id.in_(list(codes)),
            m.QuestionnaireAnswer.value.is_not(None),
            m.QuestionnaireAnswer.block_id.is_not(None),
        )
    ).all()
    answers = []
    for pid, block_id, instrument, item, stored in rows:
        if block_id is None or stored is None:
            continue
        value = float(stored)
        # A block the snapshot does not name (an unreadable old protocol) is read by its
        # id's prefix ("hc_block" → HC) rather than dropped.
        condition = block_conditions.get(block_id) or _condition(block_id.split("_")[0])
        if condition is None:
            continue
        default = _TLX_SCALE if item.startswith("tlx_") else _LIKERT_SCALE
        low, high = item_scales.get(item, default)
        answers.append(
            QuestionnaireAnswer(
                codes[pid],
                condition,
                instrument,
                item,
                float(value),
                min(low, value),
                max(high, value),
            )
        )
    return sorted(answers, key=lambda a: (a.participant, a.instrument, a.item, a.condition))


def _codes(values: Iterable[str]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(values))


def load_analysis_input(
    session: Session, study_id: int, *, consistency_study_id: int | None = None
) -> AnalysisInput:
    """Everything the report needs from study `study_id`.

    `consistency_study_id` names a separate study (e.g. one run with
    `laskey2017_consistency.yaml`) whose consistency frames are analysed with this one,
    as the paper ran its consistency study as a follow-up with 5 of its participants.
    """
    study = session.get(m.Study, study_id)
    if study is None:
        raise StudyNotFoundError(f"no study with id {study_id}")
    scale, blocks, items, evaluation_set = _protocol_facts(study.protocol_snapshot)
    codes, reasons = participants_with_reasons(session, study_id)
    excluded = tuple(reasons)
    consistency = _consistency(session, codes)
    consistency_codes: tuple[str, ...] = ()
    if consistency_study_id is not None and consistency_study_id != study_id:
        if session.get(m.Study, consistency_study_id) is None:
            raise StudyNotFoundError(f"no study with id {consistency_study_id}")
        other_codes, _ = participants_of(session, consistency_study_id)
        consistency += _consistency(session, other_codes)
        consistency_codes = _codes(other_codes.values())
    participants = _codes(codes.values())
    return AnalysisInput(
        study=f"{study.id} {study.name}",
        participants=participants,
        success=tuple(_success(session, codes, evaluation_set)),
        trials=tuple(_trials(session, codes, evaluation_set)),
        surrogate_loss=tuple(_surrogate(session, codes, scale)),
        consistency=tuple(consistency),
        gripper_paths=tuple(_gripper_paths(session, codes)),
        questionnaire=tuple(_questionnaire(session, codes, blocks, items)),
        excluded=excluded,
        exclusion_reasons=reasons,
        consistency_participants=tuple(c for c in consistency_codes if c not in participants),
        control_scale=scale,
        baselines=_baselines(study),
        interventions=tuple(intervention_records(session, codes)),
        latency=tuple(latency_samples(session, codes)),
        latency_flag_ms=_latency_flag(study.protocol_snapshot),
    )


def _latency_flag(snapshot: Mapping[str, Any]) -> float:
    """The protocol's round-trip p95 threshold (its default when unset or unreadable)."""
    from lfd_study.study.protocol import protocol_from_snapshot
    from lfd_study.study.protocol_settings import DEFAULT_LATENCY_FLAG_MS

    try:
        return protocol_from_snapshot(dict(snapshot)).settings.latency_flag_ms
    except ValueError:
        return DEFAULT_LATENCY_FLAG_MS


def _baselines(study: m.Study) -> dict[str, Any] | None:
    """The study's state-set baselines, if cached (a report never spends minutes on them)."""
    from lfd_study.learning.baselines import cached_baselines
    from lfd_study.study.protocol import protocol_from_snapshot
    from lfd_study.study.sim_setup import world_config

    try:
        protocol = protocol_from_snapshot(dict(study.protocol_snapshot))
        found = cached_baselines(world_config(protocol.settings), version=study.state_set_version)
    except ValueError:
        return None
    return None if found is None else found.summary()
