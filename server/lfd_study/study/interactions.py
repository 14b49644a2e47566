"""The interaction log: leaving the tab, the window losing focus, fullscreen changes.

The browser batches events and sends them over HTTP (``sendBeacon`` when the page is
being hidden or unloaded, when a socket may already be gone); each carries the page's
random ``client_id`` and a sequence number, so a batch sent twice is stored once. The
phase is the one the page was showing (checked to exist in the participant's plan), the
trajectory one of their own (another participant's id is refused, nothing stored).

A trajectory counts as *recorded while hidden* when a ``hidden`` event names it, or when
the server received a ``hidden`` event between its start and its end: the dashboard flags
it and the exports carry the log for the analyst to decide.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import Trajectory
from lfd_study.db.remote_models import InteractionEvent
from lfd_study.study import repository as repo
from lfd_study.study.errors import InvalidInput, NotFound
from lfd_study.study.kernel.context import context_of, get_participant

EVENTS = (
    "hidden",
    "visible",
    "blur",
    "focus",
    "fullscreen_enter",
    "fullscreen_exit",
    "pagehide",
)
MAX_BATCH = 200


@dataclass(frozen=True)
class EventIn:
    seq: int
    event: str
    phase_index: int
    trajectory_id: int | None
    client_time: float


def record_events(
    session: Session, participant_id: int, client_id: str, events: Sequence[EventIn]
) -> int:
    """Store a batch; returns how many were new (a resent event is skipped)."""
    if not events or len(events) > MAX_BATCH:
        raise InvalidInput(f"send between 1 and {MAX_BATCH} events")
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    own = {t.id for t in repo.participant_trajectories(session, participant_id)}
    seen = set(
        session.scalars(
            select(InteractionEvent.seq).where(
                InteractionEvent.participant_id == participant_id,
                InteractionEvent.client_id == client_id,
                InteractionEvent.seq.in_([e.seq for e in events]),
            )
        )
    )
    rows = []
    for e in events:
        if e.event not in EVENTS:
            raise InvalidInput(f"unknown event {e.event!r}")
        planned = ctx.phase(e.phase_index)
        if planned is None:
            raise InvalidInput(f"phase {e.phase_index} is not in your protocol")
        if e.trajectory_id is not None and e.trajectory_id not in own:
            raise NotFound("unknown trajectory")
        if e.seq in seen:
            continue
        seen.add(e.seq)
        rows.append(
            InteractionEvent(
                participant_id=participant_id,
                client_id=client_id,
                seq=e.seq,
                event=e.event,
                phase_index=e.phase_index,
                phase_id=planned.phase.id,
                trajectory_id=e.trajectory_id,
                client_time=e.client_time,
            )
        )
    try:
        with session.begin_nested():
            session.add_all(rows)
            session.flush()
    except IntegrityError:
        # The same batch arrived twice at once (beacon and fetch): the other one stored it.
        return 0
    return len(rows)


def events_of(session: Session, participant_id: int) -> Sequence[InteractionEvent]:
    return session.scalars(
        select(InteractionEvent)
        .where(InteractionEvent.participant_id == participant_id)
        .order_by(InteractionEvent.received_at, InteractionEvent.id)
    ).all()


def hidden_trajectories(
    trajectories: Sequence[Trajectory], events: Sequence[InteractionEvent]
) -> set[int]:
    """Ids of the trajectories recorded while the participant's tab was hidden."""
    hidden = [e for e in events if e.event == "hidden"]
    flagged = {e.trajectory_id for e in hidden if e.trajectory_id is not None}
    for traj in trajectories:
        end = traj.finished_at
        for e in hidden:
            if e.received_at >= traj.started_at and (end is None or e.received_at <= end):
                flagged.add(traj.id)
                break
    return flagged & {t.id for t in trajectories}


def participant_log(
    session: Session, participant_id: int
) -> tuple[list[InteractionEvent], set[int]]:
    """The log and the flagged trajectories of one participant (for the dashboard)."""
    get_participant(session, participant_id)
    events = list(events_of(session, participant_id))
    trajectories = repo.participant_trajectories(session, participant_id)
    return events, hidden_trajectories(trajectories, events)
