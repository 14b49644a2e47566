"""The Analysis tab: the numbers and figures of `lfd_study.analysis`, for one study.

Nothing is computed here: the loader, `compute_analysis` and the figure functions are the
analysis package's, so the tab and `lfd-study report` cannot disagree. A small cache keyed
by the study's data version (its latest audit event and evaluation count) keeps the tab's
figures from recomputing the whole analysis for each image.
"""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import matplotlib as mpl
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    AuditEvent,
    Evaluation,
    Participant,
    ParticipantStatus,
    Policy,
    QuestionnaireAnswer,
    Step,
    Trajectory,
)
from lfd_study.study.errors import NotFound

FIXED_FIGURES = (
    "fig5_success_vs_demos",
    "table1_surrogate_loss",
    "fig7_consistency",
    "fig1_trajectory_overlay",
)


@dataclass(frozen=True)
class _Computed:
    data: Any  # AnalysisInput
    result: Any  # AnalysisResult


_cache: OrderedDict[tuple[int, tuple[int, ...]], _Computed] = OrderedDict()
_lock = threading.Lock()


def _version(session: Session, study_id: int) -> tuple[int, ...]:
    """Changes whenever anything the analysis reads could have changed."""
    audit = session.scalar(select(func.max(AuditEvent.id)).where(AuditEvent.study_id == study_id))
    evaluations = session.scalar(
        select(func.count())
        .select_from(Evaluation)
        .join(Policy, Policy.id == Evaluation.policy_id)
        .join(Participant, Participant.id == Policy.participant_id)
        .where(Participant.study_id == study_id)
    )
    steps = session.scalar(
        select(func.max(Step.id))
        .join(Trajectory, Trajectory.id == Step.trajectory_id)
        .join(Participant, Participant.id == Trajectory.participant_id)
        .where(Participant.study_id == study_id)
    )
    return (audit or 0, evaluations or 0, steps or 0)


def _computed(session: Session, study_id: int) -> _Computed:
    from lfd_study.analysis.compute import compute_analysis
    from lfd_study.analysis.loader import StudyNotFoundError, load_analysis_input

    key = (study_id, _version(session, study_id))
    with _lock:
        hit = _cache.get(key)
    if hit is not None:
        return hit
    try:
        data = load_analysis_input(session, study_id)
    except StudyNotFoundError as exc:
        raise NotFound(str(exc)) from exc
    computed = _Computed(data, compute_analysis(data))
    with _lock:
        _cache[key] = computed
        while len(_cache) > 8:
            _cache.popitem(last=False)
    return computed


def _slug(text: str) -> str:
    """The report's file stem for an instrument (same rule as `analysis.report`)."""
    cleaned = "".join(ch if ch.isalnum() else "_" for ch in text.lower()).strip("_")
    return cleaned or "items"


def _by_instrument(items: Any) -> dict[str, list[Any]]:
    grouped: dict[str, list[Any]] = {}
    for item in items:
        grouped.setdefault(item.instrument, []).append(item)
    return grouped


def figure_names(computed: _Computed) -> list[str]:
    from lfd_study.analysis.report_three_conditions import CURVES_STEM, LATENCY_STEM

    names = list(FIXED_FIGURES)
    if any(r.condition == "HG" for r in computed.data.success):
        names.append(CURVES_STEM)  # a three-arm study: HC, RC and HG
    if computed.data.latency:
        names.append(LATENCY_STEM)
    for instrument in _by_instrument(computed.result.questionnaire):
        names.append(f"questionnaire_{_slug(instrument)}")
    return names


def analysis(session: Session, study_id: int) -> tuple[dict[str, Any], list[str]]:
    computed = _computed(session, study_id)
    result: dict[str, Any] = computed.result.to_dict()
    result["questionnaire_outside_blocks"] = answers_outside_blocks(session, study_id)
    baselines = computed.data.baselines
    result["baselines"] = None if baselines is None else dict(baselines)
    return result, figure_names(computed)


def answers_outside_blocks(session: Session, study_id: int) -> dict[str, int]:
    """Numeric answers given outside a condition block, per instrument (participants not
    withdrawn): they belong to neither HC nor RC, so the comparison leaves them out and the
    dashboard says how many there are rather than "no answers"."""
    rows = session.execute(
        select(QuestionnaireAnswer.questionnaire, func.count())
        .join(Participant, Participant.id == QuestionnaireAnswer.participant_id)
        .where(
            Participant.study_id == study_id,
            Participant.status != ParticipantStatus.WITHDRAWN,
            QuestionnaireAnswer.block_id.is_(None),
            QuestionnaireAnswer.value.is_not(None),
        )
        .group_by(QuestionnaireAnswer.questionnaire)
    ).all()
    return {str(name): int(n) for name, n in rows}


def figure_svg(session: Session, study_id: int, name: str) -> bytes:
    """One figure as SVG (names come from a fixed list, never from a path)."""
    from lfd_study.analysis import figures

    computed = _computed(session, study_id)
    data, result = computed.data, computed.result
    if name == "fig5_success_vs_demos":
        figure = figures.success_figure(result, data.baselines)
    elif name == "table1_surrogate_loss":
        figure = figures.surrogate_loss_figure(result)
    elif name == "fig7_consistency":
        figure = figures.consistency_figure(data, result)
    elif name == "fig1_trajectory_overlay":
        figure = figures.overlay_figure(data, result)
    elif name in figure_names(computed) and name.startswith("fig_"):
        from lfd_study.analysis import report_three_conditions as three
        from lfd_study.analysis.three_conditions import analyse_three_conditions

        if name == three.CURVES_STEM:
            figure = three.curves_figure(analyse_three_conditions(data))
        else:
            figure = three.latency_figure(data)
    else:
        by_slug = {
            f"questionnaire_{_slug(i)}": (i, items)
            for i, items in _by_instrument(result.questionnaire).items()
        }
        if name not in by_slug:
            raise NotFound(f"no figure {name!r}")
        instrument, items = by_slug[name]
        figure = figures.questionnaire_figure(instrument, items)
    buffer = io.BytesIO()
    with mpl.rc_context({"svg.hashsalt": "lfd-study", "svg.fonttype": "path"}):
        figure.savefig(buffer, format="svg", metadata={"Date": None})
    return buffer.getvalue()
