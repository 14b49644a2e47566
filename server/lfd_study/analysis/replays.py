"""Read a consistency study's demonstrations frame by frame, for `lfd-study calibrate`.

The report needs only the (teleoperated, retroactive) control pairs (`loader._consistency`);
calibrating synthetic participants needs more: every frame's stored state (the intent of
the model is the supervisor's label of that state), in order, including frames that got
no retroactive label. Withdrawn participants are left out, as everywhere in the analysis.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from lfd_study.analysis.loader import StudyNotFoundError, latest_labels, participants_of
from lfd_study.db import models as m

StoredControl = tuple[float, float]
"""A stored (rotation, extension) pair, as the database keeps a step's control or label."""


@dataclass(frozen=True)
class ConsistencyReplay:
    """One teleoperated consistency demonstration and its relabelling (None: no label)."""

    participant: str
    trajectory: int
    states: tuple[str, ...]  # SceneState JSON, one per control step
    teleop: tuple[StoredControl, ...]
    relabel: tuple[StoredControl | None, ...]


def consistency_replays(session: Session, study_id: int) -> list[ConsistencyReplay]:
    """Every relabelled consistency demonstration of study `study_id`, steps in order."""
    if session.get(m.Study, study_id) is None:
        raise StudyNotFoundError(f"no study with id {study_id}")
    codes, _ = participants_of(session, study_id)
    relabels = session.execute(
        select(m.Trajectory.id, m.Trajectory.source_trajectory_id).where(
            m.Trajectory.participant_id.in_(list(codes)),
            m.Trajectory.kind == m.TrajectoryKind.CONSISTENCY_RELABEL,
            m.Trajectory.source_trajectory_id.is_not(None),
        )
    ).all()
    relabel_of = {int(source): int(tid) for tid, source in relabels if source is not None}
    if not relabel_of:
        return []
    owners = dict(
        session.execute(
            select(m.Trajectory.id, m.Trajectory.participant_id).where(
                m.Trajectory.id.in_(list(relabel_of))
            )
        ).all()
    )
    labels = latest_labels(session, list(relabel_of.values()))
    steps: dict[int, list[tuple[int, str, StoredControl]]] = {}
    for tid, t, state, rotation, extension in session.execute(
        select(
            m.Step.trajectory_id,
            m.Step.t,
            m.Step.state,
            m.Step.control_rotation,
            m.Step.control_extension,
        ).where(m.Step.trajectory_id.in_(list(relabel_of)), m.Step.driver == m.Driver.HUMAN)
    ).all():
        steps.setdefault(int(tid), []).append((int(t), state, (float(rotation), float(extension))))
    replays = []
    for source, rows in sorted(steps.items()):
        rows.sort()
        relabel = relabel_of[source]
        replays.append(
            ConsistencyReplay(
                participant=codes[owners[source]],
                trajectory=source,
                states=tuple(state for _, state, _ in rows),
                teleop=tuple(control for _, _, control in rows),
                relabel=tuple(labels.get((relabel, t)) for t, _, _ in rows),
            )
        )
    return sorted(replays, key=lambda r: (r.participant, r.trajectory))
