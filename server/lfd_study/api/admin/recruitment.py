"""The dashboard's recruitment panel: the shareable link, its cap, who came through it,
the payment CSV, and a participant's interaction log.

The payment CSV is the only place panel ids leave the store: a POST (so it carries the
CSRF header and is never prefetched), audited with the experimenter's name.
"""

from __future__ import annotations

import csv
import io
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path
from fastapi.responses import Response
from pydantic import BaseModel, Field
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lfd_study.analysis.export import guard_cell
from lfd_study.api.admin import auth
from lfd_study.api.admin.auth import AdminSessionDep, CurrentAdmin
from lfd_study.api.admin.service import qr_svg
from lfd_study.api.deps import SettingsDep
from lfd_study.api.errors import ErrorBody
from lfd_study.db.models import Participant, ParticipantSession, ParticipantStatus
from lfd_study.study import interactions, recruitment
from lfd_study.study import repository as study_repo
from lfd_study.study.counterbalance import block_orders
from lfd_study.study.kernel.audit import audit
from lfd_study.study.kernel.context import get_participant, get_study
from lfd_study.study.kernel.plans import study_protocol

ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody} for code in (401, 403, 404, 409, 422)
}
Id = Annotated[int, Path(ge=1, le=2**53)]
router = APIRouter(
    prefix="/api/admin",
    tags=["admin"],
    responses=ERRORS,
    dependencies=[Depends(auth.require_admin)],
)


class RecruitmentIn(BaseModel):
    is_open: bool
    cap: int | None = Field(default=None, ge=1, le=100_000)
    id_params: list[str] = Field(default_factory=list, max_length=8)
    key_param: str | None = Field(default=None, max_length=64)


class OrderCountOut(BaseModel):
    order: list[str]
    n: int


class RecruitmentOut(BaseModel):
    """The link (None until opened once) and how recruitment stands."""

    link: str | None
    #: The link with the panel's parameters as placeholders, e.g. ``?PROLIFIC_PID={PROLIFIC_PID}``.
    panel_link: str | None
    qr_svg: str | None
    is_open: bool
    full: bool
    cap: int | None
    id_params: list[str]
    key_param: str | None
    presets: dict[str, list[str]]
    #: Participants counted against the cap (neither screened out nor withdrawn).
    enrolled: int
    by_order: list[OrderCountOut]
    by_status: dict[str, int]
    #: Participants with an open browser session now.
    live: int


class InteractionEventOut(BaseModel):
    seq: int
    event: str
    phase_index: int
    phase_id: str
    trajectory_id: int | None
    client_time: float
    received_at: str


class InteractionLogOut(BaseModel):
    events: list[InteractionEventOut]
    #: Trajectories recorded while the tab was hidden.
    hidden_trajectory_ids: list[int]


def _status(session: Session, study_id: int, base_url: str) -> RecruitmentOut:
    study = get_study(session, study_id)
    link = recruitment.link_of(session, study_id)
    by_status = {s.value: 0 for s in ParticipantStatus}
    for status, n in session.execute(
        select(Participant.status, func.count(Participant.id))
        .where(Participant.study_id == study_id)
        .group_by(Participant.status)
    ):
        by_status[status.value] = int(n)
    orders = block_orders(study_protocol(study).block_ids)
    counts = [0] * len(orders)
    for p in study_repo.participants_of(session, study_id):
        if p.status in recruitment.NOT_COUNTED:
            continue
        current = study_repo.current_order(session, p.id)
        if current is not None and current.block_order in orders:
            counts[orders.index(current.block_order)] += 1
    live = session.scalar(
        select(func.count(ParticipantSession.id))
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .where(
            Participant.study_id == study_id,
            ParticipantSession.active_participant_id.is_not(None),
        )
    )
    presets = {k: v[0] for k, v in recruitment.PANEL_PRESETS.items()}
    common = {
        "presets": presets,
        "by_order": [OrderCountOut(order=o, n=n) for o, n in zip(orders, counts, strict=True)],
        "by_status": by_status,
        "live": int(live or 0),
    }
    if link is None:
        return RecruitmentOut(
            link=None,
            panel_link=None,
            qr_svg=None,
            is_open=False,
            full=False,
            cap=None,
            id_params=[],
            key_param=None,
            enrolled=sum(counts),
            **common,
        )
    st = recruitment.link_status(session, link)
    url = f"{base_url.rstrip('/')}/r/{st.token}"
    panel = url + "?" + "&".join(f"{p}={{{p}}}" for p in st.id_params) if st.id_params else url
    return RecruitmentOut(
        link=url,
        panel_link=panel,
        qr_svg=qr_svg(url),
        is_open=st.is_open,
        full=st.full,
        cap=st.cap,
        id_params=list(st.id_params),
        key_param=st.key_param,
        enrolled=st.enrolled,
        **common,
    )


@router.get("/studies/{study_id}/recruitment", operation_id="adminGetRecruitment")
def get_recruitment(
    study_id: Id, session: AdminSessionDep, settings: SettingsDep
) -> RecruitmentOut:
    """The study's shareable link, its QR code and the recruitment counts."""
    return _status(session, study_id, settings.participant_base_url())


@router.put("/studies/{study_id}/recruitment", operation_id="adminSetRecruitment")
def set_recruitment(
    study_id: Id,
    body: RecruitmentIn,
    admin: CurrentAdmin,
    session: AdminSessionDep,
    settings: SettingsDep,
) -> RecruitmentOut:
    """Open, close or reconfigure the link (panel parameters, the identifying one, cap)."""
    recruitment.configure_link(
        session,
        study_id,
        is_open=body.is_open,
        cap=body.cap,
        id_params=body.id_params,
        key_param=body.key_param,
        actor=admin.actor,
    )
    return _status(session, study_id, settings.participant_base_url())


@router.post(
    "/studies/{study_id}/payments.csv",
    operation_id="adminExportPayments",
    response_class=Response,
)
def export_payments(study_id: Id, admin: CurrentAdmin, session: AdminSessionDep) -> Response:
    """Panel ids with completion status, for bonuses and payments (audited)."""
    get_study(session, study_id)
    rows = recruitment.payment_rows(session, study_id)
    link = recruitment.link_of(session, study_id)
    params = list(link.id_params) if link else sorted({k for r in rows for k in r.values})
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow([*params, "participant_code", "status", "completed_at"])
    for r in rows:
        writer.writerow(
            [guard_cell(r.values.get(p, "")) for p in params] + [r.code, r.status, r.completed_at]
        )
    audit(session, admin.actor, "export.payments", study_id=study_id, rows=len(rows))
    return Response(
        buffer.getvalue(),
        media_type="text/csv",
        headers={
            "Content-Disposition": f'attachment; filename="study-{study_id}-payments.csv"',
            "Cache-Control": "no-store",
        },
    )


@router.get("/participants/{participant_id}/interactions", operation_id="adminGetInteractions")
def get_interactions(participant_id: Id, session: AdminSessionDep) -> InteractionLogOut:
    """The participant's interaction log and the trajectories recorded while hidden."""
    get_participant(session, participant_id)
    events, hidden = interactions.participant_log(session, participant_id)
    return InteractionLogOut(
        events=[
            InteractionEventOut(
                seq=e.seq,
                event=e.event,
                phase_index=e.phase_index,
                phase_id=e.phase_id,
                trajectory_id=e.trajectory_id,
                client_time=e.client_time,
                received_at=e.received_at.isoformat(),
            )
            for e in events
        ],
        hidden_trajectory_ids=sorted(hidden),
    )
