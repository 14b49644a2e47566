"""The self-enrolling study link: one URL posted on a panel enrols participants itself.

- A visit without the panel's identifying parameter enrols a new participant (a browser
  that already holds this study's cookie resumes instead). A visit with it — e.g.
  ``?PROLIFIC_PID=…&STUDY_ID=…&SESSION_ID=…`` — returns the same participant on every
  later visit, however many arrive at once: the link's row is locked for the visit
  (``FOR UPDATE`` on PostgreSQL; SQLite's ``BEGIN IMMEDIATE`` serialises writers anyway),
  and ``external_ids`` is unique per study on the HMAC of the id as the last word.
- The participant's cookie token is an HMAC of their enrolment number under the link's
  secret, so a revisit can be handed the same token without the store keeping it; only
  its SHA-256 is stored, as for experimenter-made links.
- A new participant gets the block order that fewest counted participants have
  (`counterbalance.next_balanced_order`), so screen-outs and withdrawals early in a study
  do not unbalance it. Counted are participants neither screened out nor withdrawn; the
  cap counts them too, and a full or closed link enrols nobody (a known id still resumes).
- Panel ids never leave this module except through :func:`payment_rows`, the
  experimenter's explicit payment download.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import OrderAssignment, Participant, ParticipantStatus, Study, utcnow
from lfd_study.db.remote_models import ExternalId, RecruitmentLink
from lfd_study.study import repository as repo
from lfd_study.study.counterbalance import next_balanced_order
from lfd_study.study.enrolment import enrol_one
from lfd_study.study.errors import Conflict, InvalidInput, NotFound
from lfd_study.study.kernel.audit import audit
from lfd_study.study.kernel.context import get_study
from lfd_study.study.kernel.plans import study_protocol

#: Panels' parameter names (the dashboard offers them; any list of names may be given).
PANEL_PRESETS: dict[str, tuple[list[str], str | None]] = {
    "prolific": (["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"], "PROLIFIC_PID"),
    "mturk": (["workerId", "assignmentId", "hitId"], "workerId"),
    "sona": (["id"], "id"),
    "anonymous": ([], None),
}
PARAM_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
#: Panel ids are short tokens; anything else is refused, not stored.
PARAM_VALUE = re.compile(r"^[A-Za-z0-9_.@:-]{1,128}$")
#: Participants counted against the cap and the order balance.
NOT_COUNTED = (ParticipantStatus.SCREENED_OUT, ParticipantStatus.WITHDRAWN)


@dataclass(frozen=True)
class Visit:
    """Who a visit of the link is: the participant and the cookie token to hand them."""

    participant_id: int
    token: str
    resumed: bool


@dataclass(frozen=True)
class LinkStatus:
    token: str
    is_open: bool
    full: bool
    cap: int | None
    enrolled: int
    id_params: tuple[str, ...]
    key_param: str | None


def _participant_token(link: RecruitmentLink, enrol_seq: int) -> str:
    mac = hmac.new(link.secret.encode(), f"participant:{enrol_seq}".encode(), hashlib.sha256)
    return mac.hexdigest()


def _key_hmac(link: RecruitmentLink, key: str) -> str:
    return hmac.new(link.secret.encode(), f"external:{key}".encode(), hashlib.sha256).hexdigest()


def _counted(session: Session, study_id: int) -> int:
    return int(
        session.scalar(
            select(func.count(Participant.id)).where(
                Participant.study_id == study_id, Participant.status.not_in(NOT_COUNTED)
            )
        )
        or 0
    )


def link_of(session: Session, study_id: int) -> RecruitmentLink | None:
    return session.scalar(select(RecruitmentLink).where(RecruitmentLink.study_id == study_id))


def link_status(session: Session, link: RecruitmentLink) -> LinkStatus:
    enrolled = _counted(session, link.study_id)
    return LinkStatus(
        token=link.token,
        is_open=link.is_open,
        full=link.cap is not None and enrolled >= link.cap,
        cap=link.cap,
        enrolled=enrolled,
        id_params=tuple(link.id_params),
        key_param=link.key_param,
    )


def configure_link(
    session: Session,
    study_id: int,
    *,
    is_open: bool,
    cap: int | None,
    id_params: Sequence[str],
    key_param: str | None,
    actor: str,
) -> RecruitmentLink:
    """Open, close or reconfigure the study's link (made on first use; audited)."""
    get_study(session, study_id)
    params = list(dict.fromkeys(id_params))
    bad = [p for p in params if not PARAM_NAME.match(p)]
    if bad:
        raise InvalidInput(f"parameter names must be letters, digits and _: {bad}")
    if len(params) > 8:
        raise InvalidInput("at most 8 panel parameters")
    if key_param is not None and key_param not in params:
        raise InvalidInput(f"the identifying parameter {key_param!r} must be one of {params}")
    if cap is not None and not 1 <= cap <= 100_000:
        raise InvalidInput("the cap must be between 1 and 100000")
    link = link_of(session, study_id)
    if link is None:
        link = RecruitmentLink(
            study_id=study_id,
            token=secrets.token_urlsafe(18),
            secret=secrets.token_hex(32),
            id_params=params,
        )
        session.add(link)
    link.is_open = is_open
    link.cap = cap
    link.id_params = params
    link.key_param = key_param
    link.updated_at = utcnow()
    session.flush()
    audit(
        session,
        actor,
        "recruitment.configure",
        study_id=study_id,
        is_open=is_open,
        cap=cap,
        id_params=params,
        key_param=key_param,
    )
    return link


def _locked_link(session: Session, token: str) -> RecruitmentLink:
    if not token or len(token) > 64:
        raise NotFound("unknown study link")
    link = session.scalar(
        select(RecruitmentLink).where(RecruitmentLink.token == token).with_for_update()
    )
    if link is None:
        raise NotFound("unknown study link")
    return link


def _panel_values(link: RecruitmentLink, params: Mapping[str, str]) -> dict[str, str]:
    values = {}
    for name in link.id_params:
        value = params.get(name)
        if value is None or value == "":
            continue
        if not PARAM_VALUE.match(value):
            raise InvalidInput(f"the link's {name} is not a valid id")
        values[name] = value
    return values


def _least_filled_order(session: Session, study: Study) -> int:
    """The balanced design's least-used row among the participants who count."""
    current = (
        select(OrderAssignment.participant_id, func.max(OrderAssignment.seq).label("seq"))
        .join(Participant, Participant.id == OrderAssignment.participant_id)
        .where(Participant.study_id == study.id, Participant.status.not_in(NOT_COUNTED))
        .group_by(OrderAssignment.participant_id)
        .subquery()
    )
    used = session.execute(
        select(OrderAssignment.order_index).join(
            current,
            (OrderAssignment.participant_id == current.c.participant_id)
            & (OrderAssignment.seq == current.c.seq),
        )
    ).scalars()
    index, _ = next_balanced_order(study_protocol(study).block_ids, used)
    return index


def needs_start(session: Session, token: str, current_participant: Participant | None) -> bool:
    """An anonymous link's visit by a browser without this study's cookie: it enrols only
    after "Start" (a POST), so that link previews and prefetching enrol nobody."""
    link = _locked_link(session, token)
    if link.key_param is not None:
        return False
    return current_participant is None or current_participant.study_id != link.study_id


def visit(
    session: Session,
    token: str,
    params: Mapping[str, str],
    *,
    current_participant: Participant | None = None,
) -> Visit:
    """Resolve a visit of the link `token` to a participant, enrolling one if it is new."""
    link = _locked_link(session, token)
    values = _panel_values(link, params)
    key = values.get(link.key_param) if link.key_param else None
    if link.key_param and key is None:
        raise InvalidInput(f"this study link needs your {link.key_param}; open it from the panel")
    study = get_study(session, link.study_id)
    if key is not None:
        known = session.scalar(
            select(ExternalId).where(
                ExternalId.study_id == study.id, ExternalId.key_hmac == _key_hmac(link, key)
            )
        )
        if known is not None:
            known.visits += 1
            known.last_seen_at = utcnow()
            participant = session.get_one(Participant, known.participant_id)
            return Visit(participant.id, _participant_token(link, participant.enrol_seq), True)
    elif current_participant is not None and current_participant.study_id == study.id:
        return Visit(
            current_participant.id,
            _participant_token(link, current_participant.enrol_seq),
            True,
        )
    if not link.is_open:
        raise Conflict("this study is not taking participants at the moment", 410)
    if link.cap is not None and _counted(session, study.id) >= link.cap:
        raise Conflict("this study has all the participants it needs; thank you", 410)
    enrol_seq = repo.next_enrol_seq(session, study.id)
    participant_token = _participant_token(link, enrol_seq)
    order_index = _least_filled_order(session, study)
    try:
        with session.begin_nested():
            enrolled = enrol_one(
                session,
                study,
                enrol_seq,
                order_index,
                participant_token,
                actor="recruitment",
                source="self_enrolled",
            )
            if key is not None:
                session.add(
                    ExternalId(
                        participant_id=enrolled.participant_id,
                        study_id=study.id,
                        key_hmac=_key_hmac(link, key),
                        values=values,
                    )
                )
            session.flush()
    except IntegrityError as exc:  # pragma: no cover - the row lock makes this unreachable
        raise Conflict("another visit enrolled at the same moment; open the link again") from exc
    return Visit(enrolled.participant_id, participant_token, False)


@dataclass(frozen=True)
class PaymentRow:
    code: str
    values: dict[str, str]
    status: str
    completed_at: str


def payment_rows(session: Session, study_id: int) -> list[PaymentRow]:
    """Panel ids with each participant's status: the payment CSV (experimenter only)."""
    rows = session.execute(
        select(Participant, ExternalId)
        .join(ExternalId, ExternalId.participant_id == Participant.id)
        .where(Participant.study_id == study_id)
        .order_by(Participant.enrol_seq)
    ).all()
    return [
        PaymentRow(
            code=p.code,
            values={str(k): str(v) for k, v in e.values.items()},
            status=p.status.value,
            completed_at=p.completed_at.isoformat() if p.completed_at else "",
        )
        for p, e in rows
    ]


def external_values(session: Session, participant_id: int) -> dict[str, str]:
    """The participant's own panel parameters (for their completion redirect only)."""
    row = session.scalar(select(ExternalId).where(ExternalId.participant_id == participant_id))
    return {str(k): str(v) for k, v in row.values.items()} if row else {}
