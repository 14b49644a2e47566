"""How many slots each phase has, which are filled, and each policy's dataset size.

These counts are the protocol's arithmetic (RC or HG iteration k trains on the demos of
every earlier phase feeding its condition plus k rounds of this one); the phase machine,
the task ladder and the status read models all ask them here, so none recomputes them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Trajectory,
)
from lfd_study.study import repository as repo
from lfd_study.study.kernel.context import (
    ParticipantContext,
)
from lfd_study.study.protocol import (
    CONDITIONS,
    ITERATION_CONDITION,
    ConsistencyRelabelPhase,
    HcDemosPhase,
    IterationPhase,
    PlannedPhase,
)


def iteration_policy_size(ctx: ParticipantContext, planned: PlannedPhase, iteration: int) -> int:
    """Dataset size of θ_iteration for this rc_iterations or hg_iterations phase."""
    assert isinstance(planned.phase, IterationPhase)
    condition = ITERATION_CONDITION[planned.phase.kind]
    before = sum(
        _phase_demo_count(p) for p in ctx.plan[: planned.index] if condition in p.conditions
    )
    return before + iteration * planned.phase.n


def _phase_demo_count(planned: PlannedPhase) -> int:
    phase = planned.phase
    if isinstance(phase, IterationPhase):
        return phase.n * phase.iterations
    if isinstance(phase, HcDemosPhase):
        return phase.n
    return 0


def slot_count(phase: Any, session: Session, ctx: ParticipantContext, planned: PlannedPhase) -> int:
    if isinstance(phase, IterationPhase):
        return int(phase.n * phase.iterations)
    if isinstance(phase, ConsistencyRelabelPhase):
        return len(relabel_sources(session, ctx, phase))
    return int(phase.n)


def filled_slots(trajectories: Sequence[Trajectory]) -> set[int]:
    return {t.slot for t in trajectories if t.kept}


def next_slot(filled: set[int]) -> int:
    slot = 0
    while slot in filled:
        slot += 1
    return slot


def relabel_sources(
    session: Session, ctx: ParticipantContext, phase: ConsistencyRelabelPhase
) -> list[Trajectory]:
    source = next(p for p in ctx.plan if p.phase.id == phase.source)
    return [t for t in repo.phase_trajectories(session, ctx.participant.id, source.index) if t.kept]


def demo_counts(session: Session, participant_id: int) -> dict[str, int]:
    counts: dict[str, int] = dict.fromkeys(CONDITIONS, 0)
    for conditions in repo.kept_demo_conditions(session, participant_id):
        for c in conditions:
            counts[c] += 1
    return counts
