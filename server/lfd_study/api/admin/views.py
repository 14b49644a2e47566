"""The dashboard's HTTP routes: thin handlers over `admin.service`, `analysis`, `exports`.

Three routers, joined into :data:`admin_router`:
- ``login_router`` — ``POST /api/admin/login``, the only admin route without a session;
- ``api_router`` — everything else under ``/api/admin``, guarded by the router-level
  :func:`~lfd_study.api.admin.auth.require_admin` (deny by default, CSRF on writes);
- ``page_router`` — ``GET /admin``, the dashboard's static page (no data in it).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, BackgroundTasks, Depends, Path, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse

from lfd_study.api.admin import analysis as analysis_service
from lfd_study.api.admin import auth, exports, protocols, recruitment, replays, service
from lfd_study.api.admin.auth import AdminSessionDep, CurrentAdmin
from lfd_study.api.admin.schemas import (
    AnalysisOut,
    AuditPageOut,
    CreateStudyIn,
    DeleteDataIn,
    DeletedOut,
    EnrolIn,
    EnrolOut,
    EvaluateOut,
    JobOut,
    JobRetryIn,
    LatencyOut,
    LiveOut,
    LoginIn,
    OkOut,
    OrderIn,
    ParticipantDetailOut,
    ProgressOut,
    ProtocolErrorOut,
    ProtocolFileOut,
    ReplayOut,
    ServerMetricsOut,
    SessionOut,
    StatusIn,
    StudyDetailOut,
    StudyOut,
)
from lfd_study.api.deps import SettingsDep
from lfd_study.api.errors import ErrorBody
from lfd_study.api.live_watch import LiveWatch
from lfd_study.api.services import services_of
from lfd_study.db.engine import unit_of_work
from lfd_study.study.errors import NotAuthenticated

ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody} for code in (401, 403, 404, 409, 422, 429)
}
Id = Annotated[int, Path(ge=1, le=2**53)]
FigureName = Annotated[str, Path(pattern=r"^[a-z0-9_]{1,80}$")]

login_router = APIRouter(prefix="/api/admin", tags=["admin"], responses=ERRORS)
api_router = APIRouter(
    prefix="/api/admin",
    tags=["admin"],
    responses=ERRORS,
    dependencies=[Depends(auth.require_admin)],
)
page_router = APIRouter()


def _live_ids(request: Request) -> set[int]:
    """Participants with an open teleop socket in this process (the web app's hub)."""
    return set(services_of(request.app).hub.connections)


def _stream(download: exports.Download) -> StreamingResponse:
    return StreamingResponse(
        download.chunks(),
        media_type=download.media_type,
        headers={
            "Content-Disposition": f'attachment; filename="{download.filename}"',
            "Cache-Control": "no-store",
            "X-Content-Type-Options": "nosniff",
        },
    )


# ------------------------------------------------------------------------------- session


@login_router.post("/login", operation_id="adminLogin")
def login(body: LoginIn, request: Request, response: Response, settings: SettingsDep) -> SessionOut:
    """Exchange a username and password for a dashboard session (rate-limited)."""
    auth.check_origin(request)
    # Its own unit of work: a failed attempt must be committed although the answer is 401.
    with unit_of_work(services_of(request.app).session_factory) as session:
        result = auth.login(
            session,
            body.username,
            body.password,
            limiter=auth.client_limiter(request),
            client=auth.client_key(request),
        )
    if result is None:
        raise NotAuthenticated("wrong username or password")
    auth.set_session_cookie(response, result.token, settings)
    response.headers["Cache-Control"] = "no-store"
    ident = result.identity
    return SessionOut(
        username=ident.username, csrf_token=ident.csrf_token, expires_at=ident.expires_at
    )


@api_router.get("/session", operation_id="adminSession")
def current_session(admin: CurrentAdmin, response: Response) -> SessionOut:
    """Who is logged in, and the CSRF token this page must send with its writes."""
    response.headers["Cache-Control"] = "no-store"
    return SessionOut(
        username=admin.username, csrf_token=admin.csrf_token, expires_at=admin.expires_at
    )


@api_router.post("/logout", operation_id="adminLogout")
def logout(
    admin: CurrentAdmin, session: AdminSessionDep, response: Response, settings: SettingsDep
) -> OkOut:
    auth.logout(session, admin)
    auth.clear_session_cookie(response, settings)
    return OkOut()


# ------------------------------------------------------------------------------- studies


@api_router.get("/protocols", operation_id="adminListProtocols")
def list_protocols() -> list[ProtocolFileOut]:
    """The protocol files shipped in `study_protocols/`."""
    return protocols.protocol_files()


@api_router.get("/studies", operation_id="adminListStudies")
def list_studies(session: AdminSessionDep) -> list[StudyOut]:
    return service.list_studies(session)


@api_router.post(
    "/studies",
    operation_id="adminCreateStudy",
    responses={422: {"model": ProtocolErrorOut}},
    response_model=StudyOut,
)
def create_study(
    body: CreateStudyIn, admin: CurrentAdmin, session: AdminSessionDep
) -> StudyOut | JSONResponse:
    """Create a study from a shipped protocol or an uploaded YAML file (validated)."""
    try:
        return service.create_study(
            session,
            admin,
            library_file=body.library_file,
            upload_name=body.upload_name,
            upload_text=body.upload_text,
            name=body.name,
        )
    except protocols.ProtocolInvalid as exc:
        return JSONResponse(
            status_code=422,
            content=ProtocolErrorOut(detail=exc.message, problems=exc.problems).model_dump(),
        )


@api_router.get("/studies/{study_id}", operation_id="adminGetStudy")
def get_study(study_id: Id, session: AdminSessionDep) -> StudyDetailOut:
    """The study, its protocol and its counterbalancing table."""
    return service.study_detail(session, study_id)


@api_router.post("/studies/{study_id}/participants", operation_id="adminEnrol")
def enrol(
    study_id: Id,
    body: EnrolIn,
    admin: CurrentAdmin,
    session: AdminSessionDep,
    settings: SettingsDep,
) -> EnrolOut:
    """Enrol participants; their links and QR codes are shown once (only hashes are kept)."""
    # Links use the configured public address, not the request's Host header: a forged
    # Host would otherwise print links (and QR codes) that send participants elsewhere.
    base_url = settings.participant_base_url()
    enrolled = service.enrol(session, admin, study_id, body.n, base_url)
    return EnrolOut(enrolled=enrolled)


@api_router.get("/studies/{study_id}/progress", operation_id="adminStudyProgress")
def study_progress(study_id: Id, request: Request, session: AdminSessionDep) -> ProgressOut:
    """Live progress of every participant (the dashboard polls this)."""
    return service.progress(session, study_id, _live_ids(request))


@api_router.get("/studies/{study_id}/audit", operation_id="adminStudyAudit")
def study_audit(
    study_id: Id,
    session: AdminSessionDep,
    before_id: Annotated[int | None, Query(ge=1)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> AuditPageOut:
    return service.audit_page(session, study_id, before_id, limit)


@api_router.get("/audit", operation_id="adminAudit")
def all_audit(
    session: AdminSessionDep,
    before_id: Annotated[int | None, Query(ge=1)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> AuditPageOut:
    """The whole audit log, newest first (logins, exports, every study)."""
    return service.audit_page(session, None, before_id, limit)


@api_router.get("/server", operation_id="adminServerMetrics")
def server_metrics(request: Request, session: AdminSessionDep) -> ServerMetricsOut:
    """This web process's live figures (the same instruments as `/metrics`)."""
    summary = services_of(request.app).metrics.summary(session)
    latency = {
        name: LatencyOut(
            count=q.count,
            p50_ms=None if q.p50 is None else round(q.p50 * 1e3, 2),
            p99_ms=None if q.p99 is None else round(q.p99 * 1e3, 2),
        )
        for name, q in summary.pop("latency").items()
    }
    return ServerMetricsOut(latency=latency, **summary)


# --------------------------------------------------------------------------- participants


@api_router.get("/participants/{participant_id}", operation_id="adminGetParticipant")
def get_participant(
    participant_id: Id, request: Request, session: AdminSessionDep
) -> ParticipantDetailOut:
    """Progress, trajectories, policies with their evaluations, and jobs of a participant."""
    return service.participant_detail(session, participant_id, _live_ids(request))


@api_router.post("/participants/{participant_id}/status", operation_id="adminSetStatus")
def set_status(
    participant_id: Id,
    body: StatusIn,
    admin: CurrentAdmin,
    session: AdminSessionDep,
    request: Request,
    background: BackgroundTasks,
) -> OkOut:
    """Pause, resume (status ``active``) or withdraw a participant (data kept, audited).

    The participant's open page hears of it at once: after the commit this server's watch
    reads again (other servers' within their next quarter second)."""
    service.set_status(session, admin, participant_id, body.status, body.reason)
    background.add_task(_push_status, services_of(request.app).watch)
    return OkOut()


async def _push_status(watch: LiveWatch) -> None:
    watch.poke()


@api_router.post("/participants/{participant_id}/delete-data", operation_id="adminDeleteData")
def delete_data(
    participant_id: Id, body: DeleteDataIn, admin: CurrentAdmin, session: AdminSessionDep
) -> DeletedOut:
    """Delete a withdrawn participant's recorded data, when they asked for it (audited)."""
    counts = service.delete_withdrawn_data(
        session, admin, participant_id, body.confirm_code, body.reason
    )
    return DeletedOut(deleted=counts)


@api_router.post("/participants/{participant_id}/order", operation_id="adminOverrideOrder")
def override_order(
    participant_id: Id, body: OrderIn, admin: CurrentAdmin, session: AdminSessionDep
) -> OkOut:
    """Change a participant's block order before they reach the blocks (audited)."""
    service.override_order(session, admin, participant_id, body.block_order, body.reason)
    return OkOut()


@api_router.get("/participants/{participant_id}/live", operation_id="adminLiveView")
def live_view(
    participant_id: Id,
    session: AdminSessionDep,
    trajectory_id: Annotated[int | None, Query(ge=1)] = None,
    after_t: Annotated[int, Query(ge=-1, le=100_000)] = -1,
) -> LiveOut:
    """Read-only live view: committed steps of the open trajectory after `after_t`."""
    return replays.live(session, participant_id, trajectory_id, after_t)


@api_router.get("/trajectories/{trajectory_id}/replay", operation_id="adminReplay")
def replay(trajectory_id: Id, session: AdminSessionDep) -> ReplayOut:
    """A stored trajectory, step by step, with its controls and labels."""
    return replays.replay(session, trajectory_id)


@api_router.post("/policies/{policy_id}/evaluate", operation_id="adminEvaluatePolicy")
def evaluate_policy(policy_id: Id, admin: CurrentAdmin, session: AdminSessionDep) -> EvaluateOut:
    """Enqueue the store's evaluation job for a policy (not repeated once complete)."""
    return service.rerun_evaluation(session, admin, policy_id)


@api_router.post("/jobs/{job_id}/retry", operation_id="adminRetryJob")
def retry_job(
    job_id: Id, body: JobRetryIn, admin: CurrentAdmin, session: AdminSessionDep
) -> JobOut:
    """Queue a job that failed for good again (audited); 409 unless it failed for good."""
    return service.retry_job(session, admin, job_id, body.reason)


# ------------------------------------------------------------------------------ analysis


@api_router.get("/studies/{study_id}/analysis", operation_id="adminAnalysis")
def analysis(study_id: Id, session: AdminSessionDep) -> AnalysisOut:
    """The numbers of `lfd-study report` for this study (withdrawn participants excluded)."""
    result, figures = analysis_service.analysis(session, study_id)
    return AnalysisOut(study_id=study_id, result=result, figures=figures)


@api_router.get(
    "/studies/{study_id}/analysis/figures/{name}.svg",
    operation_id="adminAnalysisFigure",
    response_class=Response,
    responses={200: {"content": {"image/svg+xml": {}}}},
)
def analysis_figure(study_id: Id, name: FigureName, session: AdminSessionDep) -> Response:
    svg = analysis_service.figure_svg(session, study_id, name)
    return Response(
        svg,
        media_type="image/svg+xml",
        headers={"Cache-Control": "no-store", "Content-Security-Policy": "script-src 'none'"},
    )


# ------------------------------------------------------------------------------- exports


@api_router.get(
    "/studies/{study_id}/exports/csv.zip",
    operation_id="adminExportCsv",
    response_class=StreamingResponse,
)
def export_csv(
    study_id: Id,
    request: Request,
    admin: CurrentAdmin,
    session: AdminSessionDep,
    interaction_log: bool = False,
) -> StreamingResponse:
    """The study's CSV bundle with its data dictionary (zip), recorded in the audit log;
    ``interaction_log=true`` adds the interaction log (tab, focus, fullscreen events)."""
    factory = services_of(request.app).session_factory
    return _stream(
        exports.csv_bundle(session, admin, factory, study_id, interaction_log=interaction_log)
    )


@api_router.get(
    "/studies/{study_id}/exports/sqlite",
    operation_id="adminExportSqlite",
    response_class=StreamingResponse,
)
def export_sqlite(
    study_id: Id, request: Request, admin: CurrentAdmin, session: AdminSessionDep
) -> StreamingResponse:
    """The study's SQLite copy (backup API; scrubbed of other studies and of secrets)."""
    return _stream(
        exports.sqlite_copy(session, admin, services_of(request.app).session_factory, study_id)
    )


@api_router.get(
    "/studies/{study_id}/exports/dump.sql",
    operation_id="adminExportSqlDump",
    response_class=StreamingResponse,
)
def export_sql(
    study_id: Id, request: Request, admin: CurrentAdmin, session: AdminSessionDep
) -> StreamingResponse:
    """A SQL dump of the same copy."""
    return _stream(
        exports.sql_dump(session, admin, services_of(request.app).session_factory, study_id)
    )


@api_router.get(
    "/policies/{policy_id}/download",
    operation_id="adminExportPolicy",
    response_class=StreamingResponse,
)
def export_policy(
    policy_id: Id, admin: CurrentAdmin, session: AdminSessionDep
) -> StreamingResponse:
    """A policy's weights and metadata (zip)."""
    return _stream(exports.policy_bundle(session, admin, policy_id))


# ---------------------------------------------------------------------------------- page

_NOT_BUILT = """<!doctype html><meta charset="utf-8"><title>lfd-study dashboard</title>
<p>The dashboard is not built. Run <code>make frontend</code>.</p>"""


@page_router.get("/admin", include_in_schema=False, response_model=None)
def dashboard_page(settings: SettingsDep) -> FileResponse | HTMLResponse:
    page = settings.frontend_dist / "admin.html"
    if not page.is_file():
        return HTMLResponse(_NOT_BUILT, status_code=503)
    # Framing, sniffing and referrer headers come from `api.http_headers` like every page's.
    return FileResponse(page, headers={"Cache-Control": "no-cache"})


admin_router = APIRouter()
admin_router.include_router(login_router)
admin_router.include_router(api_router)
admin_router.include_router(recruitment.router)
admin_router.include_router(page_router)
