"""Remote studies' tables: the self-enrolling link, panel ids, checks, the interaction log.

Why these shapes:
- One recruitment link per study (``study_id`` unique). Its token is public by design (it
  is posted on a panel), so it is stored as is; what it may do is bounded by ``is_open``,
  ``cap`` and the server's rate limit. ``secret`` keys the HMACs below and never leaves
  the server.
- Panel ids (``PROLIFIC_PID`` ...) are personal data: they live only in
  ``external_ids``, one row per participant, which no export and no participant route
  reads. Lookups go through ``key_hmac`` (HMAC of the identifying parameter under the
  link's secret), unique per study: two simultaneous first visits with the same id can
  never make two participants. The clear values are kept for the payment CSV only.
- Check results (quiz attempts, the device check) and interaction events are
  participant data and are exported like answers; the client's ``(client_id, seq)`` makes a
  resent batch (``sendBeacon`` after a failed fetch) idempotent.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Boolean, Float, ForeignKey, Integer, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from lfd_study.db.models import Base, utcnow


class RecruitmentLink(Base):
    __tablename__ = "recruitment_links"

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), unique=True)
    token: Mapped[str] = mapped_column(String(64), unique=True)
    secret: Mapped[str] = mapped_column(String(64))
    is_open: Mapped[bool] = mapped_column(Boolean, default=True)
    #: Most participants the link enrols; None: no cap.
    cap: Mapped[int | None] = mapped_column(Integer)
    #: The panel's URL parameters to keep, e.g. ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"].
    id_params: Mapped[list[Any]]
    #: The parameter that identifies a person (a revisit with it resumes); None: anonymous.
    key_param: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class ExternalId(Base):
    __tablename__ = "external_ids"
    __table_args__ = (UniqueConstraint("study_id", "key_hmac"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), unique=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    key_hmac: Mapped[str] = mapped_column(String(64))
    #: The panel parameters as they arrived (clear text; the payment CSV only).
    values: Mapped[dict[str, Any]]
    visits: Mapped[int] = mapped_column(Integer, default=1)
    first_seen_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    last_seen_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class CheckResult(Base):
    """One attempt at a check phase (comprehension quiz, device check)."""

    __tablename__ = "check_results"
    __table_args__ = (UniqueConstraint("participant_id", "phase_index", "attempt"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    phase_index: Mapped[int] = mapped_column(Integer)
    phase_id: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(32))
    attempt: Mapped[int] = mapped_column(Integer)
    passed: Mapped[bool] = mapped_column(Boolean)
    details: Mapped[dict[str, Any]]
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class InteractionEvent(Base):
    """The tab hidden/visible, the window blurred/focused, fullscreen entered/left."""

    __tablename__ = "interaction_events"
    __table_args__ = (UniqueConstraint("participant_id", "client_id", "seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    client_id: Mapped[str] = mapped_column(String(40))
    seq: Mapped[int] = mapped_column(Integer)
    event: Mapped[str] = mapped_column(String(32))
    phase_index: Mapped[int] = mapped_column(Integer)
    phase_id: Mapped[str] = mapped_column(String(100))
    #: The trajectory on screen when it happened (the page says; checked to be theirs).
    trajectory_id: Mapped[int | None] = mapped_column(Integer)
    #: The browser's clock (ms since the epoch) and the server's receipt.
    client_time: Mapped[float] = mapped_column(Float)
    received_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
