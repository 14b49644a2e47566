"""Retroactive labelling of rollouts (practice_rc, rc_iterations, consistency_relabel).

Labels are stored per step and revision; a rollout counts as labelled once the protocol's
quota (a fraction of its steps, :func:`required_labels`) has a label. Consistency relabel
trajectories are copies of the participant's own teleoperated demos.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Label,
    Step,
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.sim.state import SceneState
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.kernel.audit import (
    canonical_json,
    sha256_hex,
)
from lfd_study.study.kernel.context import (
    LABEL_PHASES,
    LABELLABLE,
    context_of,
    get_participant,
    require_phase,
    touch,
)
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.kernel.slots import (
    filled_slots,
    next_slot,
    relabel_sources,
)
from lfd_study.study.kernel.steps import (
    control_pair,
)
from lfd_study.study.kernel.trajectories import (
    FinishResult,
    TrajectoryInfo,
    finish_result,
    owned_trajectory,
    trajectory_info,
)
from lfd_study.study.progress import (
    accept,
)
from lfd_study.study.protocol import ConsistencyRelabelPhase
from lfd_study.study.protocol_settings import Settings


@dataclass(frozen=True)
class LabelAck:
    """A stored label, with how far the rollout is from its labelling quota."""

    trajectory_id: int
    t: int
    revision: int
    duplicate: bool
    labelled_steps: int
    total_steps: int
    required_steps: int


@dataclass(frozen=True)
class StepLabel:
    """The latest revision of one step's label."""

    t: int
    rotation: float
    extension: float
    revision: int


@dataclass(frozen=True)
class ReplayView:
    """A stored rollout as the participant replays it: states, executed controls, labels."""

    trajectory_id: int
    phase_index: int
    kind: str
    success: bool | None
    settings: Settings
    initial_state: SceneState
    #: The state before each step's control, and that control (normalised).
    states: tuple[SceneState, ...]
    controls: tuple[tuple[float, float], ...]
    labels: tuple[StepLabel, ...]
    required_steps: int
    #: The robot executed these controls; hidden when relabelling one's own demos.
    show_executed: bool


def required_labels(settings: Settings, steps: int) -> int:
    """The labelling quota: how many of a rollout's `steps` need a label before it counts."""
    return math.ceil(settings.labelling.min_fraction * steps - 1e-9)


def _ack(session: Session, traj: Trajectory, t: int, revision: int, duplicate: bool) -> LabelAck:
    study = repo.get_study(session, get_participant(session, traj.participant_id).study_id)
    assert study is not None  # the foreign key guarantees it
    total = repo.step_count(session, traj.id)
    return LabelAck(
        trajectory_id=traj.id,
        t=t,
        revision=revision,
        duplicate=duplicate,
        labelled_steps=repo.labelled_step_count(session, traj.id),
        total_steps=total,
        required_steps=required_labels(study_protocol(study).settings, total),
    )


def rollout_view(session: Session, participant_id: int, trajectory_id: int) -> ReplayView:
    """One of the participant's own stored rollouts (any other reads as missing)."""
    traj = owned_trajectory(session, participant_id, trajectory_id)
    study = repo.get_study(session, get_participant(session, participant_id).study_id)
    assert study is not None  # the foreign key guarantees it
    settings = study_protocol(study).settings
    steps = repo.trajectory_steps(session, traj.id)
    states = tuple(SceneState.from_json(s.state) for s in steps)
    latest = repo.latest_labels(session, traj.id)
    return ReplayView(
        trajectory_id=traj.id,
        phase_index=traj.phase_index,
        kind=traj.kind.value,
        success=traj.success,
        settings=settings,
        initial_state=states[0] if states else SceneState.from_json(traj.initial_state),
        states=states,
        controls=tuple((s.control_rotation, s.control_extension) for s in steps),
        labels=tuple(
            StepLabel(t, lab.rotation, lab.extension, lab.revision)
            for t, lab in sorted(latest.items())
        ),
        required_steps=required_labels(settings, len(steps)),
        show_executed=traj.kind != TrajectoryKind.CONSISTENCY_RELABEL,
    )


def start_relabel(session: Session, participant_id: int, phase_index: int) -> TrajectoryInfo:
    """The next own teleoperated demo to relabel, copied into a consistency_relabel trajectory."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, phase_index, (ConsistencyRelabelPhase,))
    assert isinstance(planned.phase, ConsistencyRelabelPhase)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.COMPLETE and not traj.kept:
            return trajectory_info(session, traj)
    sources = relabel_sources(session, ctx, planned.phase)
    slot = next_slot(filled_slots(trajectories))
    source = sources[slot]
    traj = Trajectory(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=planned.phase.id,
        kind=TrajectoryKind.CONSISTENCY_RELABEL,
        conditions=[],
        slot=slot,
        attempt=0,
        initial_state=source.initial_state,
        initial_state_seed=source.initial_state_seed,
        source_trajectory_id=source.id,
        status=TrajectoryStatus.COMPLETE,
        success=source.success,
        finished_at=utcnow(),
    )
    session.add(traj)
    session.flush()
    session.add_all(
        [
            Step(
                trajectory_id=traj.id,
                t=s.t,
                state=s.state,
                control_rotation=s.control_rotation,
                control_extension=s.control_extension,
                raw_input=None,
                driver=s.driver,
                client_time=None,
                server_time=s.server_time,
                payload_sha256=s.payload_sha256,
            )
            for s in repo.trajectory_steps(session, source.id)
        ]
    )
    session.flush()
    return trajectory_info(session, traj)


def record_label(
    session: Session,
    trajectory_id: int,
    t: int,
    rotation: float,
    extension: float,
    *,
    revision: int = 1,
    client_time: float | None = None,
    frame_delay_ms: float | None = None,
) -> LabelAck:
    """Store revision `revision` of the label of step `t` (1 = first label, 2 = first edit…).

    Resending a stored revision with the same correction is a duplicate; a different
    correction under a stored revision, or a revision that skips one, is a conflict.
    """
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.kind not in LABELLABLE:
        raise InvalidInput(f"a {traj.kind.value} trajectory is not labelled")
    if isinstance(t, bool) or not isinstance(t, int):
        raise InvalidInput("t must be an integer")
    if isinstance(revision, bool) or not isinstance(revision, int) or revision < 1:
        raise InvalidInput("revision must be an integer ≥ 1")
    control = control_pair((rotation, extension), "label")
    if client_time is not None and (
        isinstance(client_time, bool)
        or not isinstance(client_time, int | float)
        or not math.isfinite(client_time)
    ):
        raise InvalidInput("client_time must be a finite number")
    if frame_delay_ms is not None and (
        isinstance(frame_delay_ms, bool)
        or not isinstance(frame_delay_ms, int | float)
        or not math.isfinite(frame_delay_ms)
        or frame_delay_ms < 0
    ):
        raise InvalidInput("frame_delay_ms must be a finite non-negative number")
    digest = sha256_hex(canonical_json([control[0], control[1]]))
    versions = repo.label_versions(session, trajectory_id, t)
    if revision <= len(versions):
        if versions[revision - 1].payload_sha256 != digest:
            raise Conflict(
                f"label revision {revision} of step t={t} was already stored with a different value"
            )
        return _ack(session, traj, t, revision, duplicate=True)
    if revision != len(versions) + 1:
        raise Conflict(
            f"step t={t} has {len(versions)} label revision(s); next is {len(versions) + 1}"
        )
    participant = get_participant(session, traj.participant_id)
    ctx = context_of(session, participant)
    require_phase(ctx, traj.phase_index, LABEL_PHASES)
    if traj.status != TrajectoryStatus.COMPLETE or traj.kept or traj.discard_reason is not None:
        raise Conflict(f"trajectory {trajectory_id} is not open for labelling")
    step = repo.step_at(session, trajectory_id, t)
    if step is None:
        raise NotFound(f"trajectory {trajectory_id} has no step t={t}")
    session.add(
        Label(
            trajectory_id=trajectory_id,
            step_id=step.id,
            t=t,
            revision=revision,
            rotation=control[0],
            extension=control[1],
            client_time=None if client_time is None else float(client_time),
            frame_delay_ms=None if frame_delay_ms is None else float(frame_delay_ms),
            payload_sha256=digest,
        )
    )
    try:
        session.flush()
    except IntegrityError as exc:
        raise Conflict("a concurrent request stored this label revision first; resend") from exc
    touch(participant)
    return _ack(session, traj, t, revision, duplicate=False)


def finish_labelling(session: Session, trajectory_id: int) -> FinishResult:
    """Close a labelled rollout once the protocol's labelling rule is met."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.kind not in LABELLABLE:
        raise InvalidInput(f"a {traj.kind.value} trajectory is not labelled")
    if traj.kept:
        return finish_result(traj, duplicate=True)
    participant = get_participant(session, traj.participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, traj.phase_index, LABEL_PHASES)
    steps = repo.step_count(session, trajectory_id)
    labelled = repo.labelled_step_count(session, trajectory_id)
    needed = required_labels(ctx.protocol.settings, steps)
    if labelled < needed:
        raise Conflict(f"label at least {needed} of {steps} steps first ({labelled} so far)")
    traj.labelled_at = utcnow()
    accept(session, ctx, planned, traj)
    session.flush()
    return finish_result(traj, duplicate=False)
