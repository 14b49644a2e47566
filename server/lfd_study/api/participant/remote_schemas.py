"""Bodies of the remote-study routes: quiz, device check, withdrawal, interaction log."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from lfd_study.api.participant.schemas import ParticipantStateOut, _In


class QuizIn(_In):
    phase_index: int = Field(ge=0, le=10_000)
    #: Which attempt this answers (the task's `attempt`): a resend is acknowledged once.
    attempt: int = Field(ge=0, le=100)
    #: Question id → index of the chosen option.
    answers: dict[str, int] = Field(max_length=30)


class QuizOut(BaseModel):
    passed: bool
    wrong: list[str]
    attempts_left: int
    screened_out: bool
    state: ParticipantStateOut


class DeviceCheckIn(_In):
    width: int = Field(ge=0, le=100_000)
    height: int = Field(ge=0, le=100_000)
    rtt_ms: float = Field(ge=0, le=600_000, allow_inf_nan=False)
    canvas_ok: bool
    input_device: Literal["gamepad", "keyboard", "unknown"]


class DeviceCheckResultOut(BaseModel):
    passed: bool
    #: Each failed threshold in words the participant can act on.
    problems: list[str]


class WithdrawIn(_In):
    #: True: delete what was recorded; False: keep it for the study.
    delete_data: bool
    reason: str = Field(default="", max_length=2000)
    #: The participant's own code typed as confirmation (as the experimenter's delete asks).
    confirm_code: str = Field(max_length=32)


class WithdrawOut(BaseModel):
    deleted: bool
    deletion_pending: bool
    state: ParticipantStateOut


class InteractionEventIn(_In):
    seq: int = Field(ge=0, le=10_000_000)
    event: Literal[
        "hidden", "visible", "blur", "focus", "fullscreen_enter", "fullscreen_exit", "pagehide"
    ]
    phase_index: int = Field(ge=0, le=10_000)
    trajectory_id: int | None = Field(default=None, ge=0, le=2**53)
    #: The browser's clock, ms since the epoch.
    t: float = Field(ge=0, le=1e14, allow_inf_nan=False)


class InteractionBatchIn(_In):
    client_id: str = Field(pattern=r"^[A-Za-z0-9_-]{8,40}$")
    events: list[InteractionEventIn] = Field(min_length=1, max_length=200)


class InteractionAck(BaseModel):
    stored: int
