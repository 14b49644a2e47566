"""The participant's HTTP routes: thin handlers over `participant.service`.

The participant is always derived from the cookie (see `deps.CurrentParticipant`), never from
an id in a path or body; ids that do appear (a trajectory, a phase index) are checked
against the participant's own place in the protocol by the engine.
"""

from __future__ import annotations

from fastapi import APIRouter, Path, Request
from fastapi.responses import RedirectResponse

from lfd_study.api.deps import (
    CurrentParticipant,
    ReadingParticipant,
    ReadSessionDep,
    ServicesDep,
    SessionDep,
    SettingsDep,
)
from lfd_study.api.errors import ErrorBody
from lfd_study.api.participant import service
from lfd_study.api.participant.schemas import (
    AdvanceIn,
    ConsentIn,
    LabelAck,
    LabelIn,
    LabellingReplayOut,
    OkOut,
    ParticipantStateOut,
    QuestionnaireIn,
    TeleopDecisionIn,
    TeleopPreviewOut,
    WatchOut,
)
from lfd_study.study.enrolment import participant_for_token

ERRORS: dict[int | str, dict[str, object]] = {
    code: {"model": ErrorBody} for code in (401, 403, 404, 409, 422)
}

router = APIRouter(prefix="/api/participant", tags=["participant"], responses=ERRORS)
link_router = APIRouter(tags=["participant"])

TrajectoryId = Path(ge=0, le=2**53)
StepIndex = Path(ge=0, le=100_000)


@link_router.get(
    "/p/{token}",
    operation_id="openParticipantLink",
    response_class=RedirectResponse,
    status_code=303,
    responses={404: {"model": ErrorBody}},
)
def open_link(
    token: str, request: Request, session: SessionDep, settings: SettingsDep
) -> RedirectResponse:
    """Exchange a participant link's token for an HttpOnly cookie and drop it from the URL."""
    participant_for_token(session, token)  # 404 for unknown links; nothing is set
    response = RedirectResponse("/app/", status_code=303)
    response.set_cookie(
        settings.cookie_name,
        token,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path="/",
        max_age=60 * 60 * 24 * 14,
    )
    response.headers["Referrer-Policy"] = "no-referrer"
    response.headers["Cache-Control"] = "no-store"
    return response


@router.get("/state", operation_id="getParticipantState")
def get_state(
    participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> ParticipantStateOut:
    """Where the participant is now; the browser shows exactly this page."""
    return service.state(services, session, participant)


@router.post("/consent", operation_id="giveConsent")
def give_consent(
    body: ConsentIn, participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> ParticipantStateOut:
    service.consent(services, session, participant, body)
    return service.state(services, session, participant)


@router.post("/advance", operation_id="advancePhase")
def advance(
    body: AdvanceIn, participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> ParticipantStateOut:
    """Leave an informational phase (instructions, watching the robot)."""
    service.advance(services, session, participant, body)
    return service.state(services, session, participant)


@router.post("/questionnaire", operation_id="answerQuestionnaire")
def answer_questionnaire(
    body: QuestionnaireIn,
    participant: CurrentParticipant,
    session: SessionDep,
    services: ServicesDep,
) -> ParticipantStateOut:
    service.questionnaire(services, session, participant, body)
    return service.state(services, session, participant)


@router.post("/teleop/decision", operation_id="decideTeleopAttempt")
def teleop_decision(
    body: TeleopDecisionIn,
    participant: CurrentParticipant,
    session: SessionDep,
    services: ServicesDep,
) -> ParticipantStateOut:
    """After a demonstration: redo it (if the protocol allows) or keep it and go on."""
    service.teleop_decision(services, session, participant, body)
    return service.state(services, session, participant)


@router.get("/teleop/preview", operation_id="getTeleopPreview")
def get_teleop_preview(
    participant: ReadingParticipant, session: ReadSessionDep
) -> TeleopPreviewOut:
    """The pile the next demonstration starts from, to look at before Begin."""
    # Read-only (a teleoperation phase's task writes nothing, and neither does the
    # preview): it draws the pile without SQLite's write lock, and the episode's start
    # then finds it drawn (`reachable_state_json`).
    return service.teleop_preview(session, participant)


@router.get("/watch", operation_id="getWatchRollout")
def get_watch(
    participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> WatchOut:
    """A rollout of the trained robot for the watch phase."""
    return service.watch(services, session, participant)


@router.get("/rollout", operation_id="getCurrentRollout")
def get_rollout(
    participant: CurrentParticipant, session: SessionDep, services: ServicesDep
) -> LabellingReplayOut:
    """The rollout to label now (made on first request), with any labels already given."""
    return service.rollout(services, session, participant)


@router.put("/rollouts/{trajectory_id}/labels/{t}", operation_id="putLabel")
def put_label(
    body: LabelIn,
    participant: CurrentParticipant,
    session: SessionDep,
    services: ServicesDep,
    trajectory_id: int = TrajectoryId,
    t: int = StepIndex,
) -> LabelAck:
    """Give (or replace) the correction for step `t`; earlier versions are kept."""
    return service.label(services, session, participant, trajectory_id, t, body)


@router.post("/rollouts/{trajectory_id}/finish", operation_id="finishLabelling")
def finish_labelling(
    participant: CurrentParticipant,
    session: SessionDep,
    services: ServicesDep,
    trajectory_id: int = TrajectoryId,
) -> ParticipantStateOut:
    """Done with this rollout (refused until the protocol's labelling rule is met)."""
    service.finish_labelling(services, session, participant, trajectory_id)
    return service.state(services, session, participant)


@router.get("/ping", operation_id="ping", include_in_schema=False)
def ping() -> OkOut:
    return OkOut()
