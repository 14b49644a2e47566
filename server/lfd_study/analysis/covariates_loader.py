"""Read the three-condition study's covariates from the store: HG rollouts' take-overs,
the round trip of every human-driven step, and how long after its frame each label was
given. Beside `loader.py` (which calls it) so that the paper's loader stays about the
paper's measures; the same rules apply: withdrawn participants' rows are left out, only
kept trajectories count, a label's current value is its highest revision."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lfd_study.analysis.inputs import Condition, InterventionRecord, LatencySample
from lfd_study.db import models as m

#: Which condition a human-driven step of each trajectory kind belongs to.
_STEP_CONDITION: dict[m.TrajectoryKind, Condition] = {
    m.TrajectoryKind.HC_DEMO: "HC",
    m.TrajectoryKind.HG_ROLLOUT: "HG",
}


def intervention_records(session: Session, codes: Mapping[int, str]) -> list[InterventionRecord]:
    """One record per kept HG rollout: its steps, who drove them, its take-over runs."""
    rows = session.execute(
        select(m.Trajectory.id, m.Trajectory.participant_id, m.Trajectory.iteration).where(
            m.Trajectory.participant_id.in_(list(codes)),
            m.Trajectory.kind == m.TrajectoryKind.HG_ROLLOUT,
            m.Trajectory.kept.is_(True),
        )
    ).all()
    if not rows:
        return []
    drivers: dict[int, list[tuple[int, m.Driver]]] = defaultdict(list)
    for tid, t, driver in session.execute(
        select(m.Step.trajectory_id, m.Step.t, m.Step.driver).where(
            m.Step.trajectory_id.in_([r[0] for r in rows])
        )
    ).all():
        drivers[tid].append((int(t), driver))
    out = []
    for tid, pid, iteration in rows:
        ordered = [d for _, d in sorted(drivers.get(tid, []))]
        runs: list[int] = []
        run = 0
        for d in ordered:
            if d == m.Driver.HUMAN:
                run += 1
            elif run:
                runs.append(run)
                run = 0
        if run:
            runs.append(run)
        out.append(
            InterventionRecord(
                codes[pid], int(iteration or 0), str(tid), len(ordered), sum(runs), tuple(runs)
            )
        )
    return sorted(out, key=lambda r: (r.participant, r.iteration, int(r.trajectory)))


def latency_samples(session: Session, codes: Mapping[int, str]) -> list[LatencySample]:
    """The browser-measured round trip of every human-driven step of HC demos and HG
    rollouts (RC's labels have no round trip: see `label_delays`)."""
    rows = session.execute(
        select(m.Trajectory.participant_id, m.Trajectory.kind, m.Step.round_trip_ms)
        .join(m.Step, m.Step.trajectory_id == m.Trajectory.id)
        .where(
            m.Trajectory.participant_id.in_(list(codes)),
            m.Trajectory.kind.in_(list(_STEP_CONDITION)),
            m.Trajectory.kept.is_(True),
            m.Step.driver == m.Driver.HUMAN,
            m.Step.round_trip_ms.is_not(None),
        )
    ).all()
    return [
        LatencySample(codes[pid], _STEP_CONDITION[kind], float(rt))
        for pid, kind, rt in rows
        if rt is not None
    ]


def label_delays(session: Session, trajectory_ids: Sequence[int]) -> dict[tuple[int, int], float]:
    """(trajectory, t) → how long after its frame the current label revision was given."""
    latest = (
        select(m.Label.trajectory_id, m.Label.t, func.max(m.Label.revision).label("revision"))
        .where(m.Label.trajectory_id.in_(list(trajectory_ids)))
        .group_by(m.Label.trajectory_id, m.Label.t)
        .subquery()
    )
    rows = session.execute(
        select(m.Label.trajectory_id, m.Label.t, m.Label.frame_delay_ms).join(
            latest,
            (m.Label.trajectory_id == latest.c.trajectory_id)
            & (m.Label.t == latest.c.t)
            & (m.Label.revision == latest.c.revision),
        )
    ).all()
    return {(int(tid), int(t)): float(d) for tid, t, d in rows if d is not None}
