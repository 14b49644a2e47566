"""Expected errors of the study engine, each with the HTTP status it maps to.

The web layer renders any :class:`AppError` with one handler (``status_code`` and
``message``). ``code`` is the error's stable machine-readable name, the same on both
transports: the ``code`` of an HTTP error body and the ``error`` of a WebSocket error
message (sent before the socket closes with its 4000–4999 code).
An AppError always means that nothing was written: engine functions validate before they
write, and the caller's unit of work rolls back on the exception.
"""

from __future__ import annotations


class AppError(Exception):
    status_code: int = 400
    code: str = "bad_request"

    def __init__(self, message: str, status_code: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        if status_code is not None:
            self.status_code = status_code


class NotFound(AppError):  # noqa: N818 - the HTTP vocabulary reads better here
    status_code = 404
    code = "not_found"


class Conflict(AppError):  # noqa: N818
    status_code = 409
    code = "conflict"


class WrongPhase(Conflict):
    """The request belongs to a phase the participant is not in (a stale tab, the back button)."""

    code = "wrong_phase"


class SessionConflict(Conflict):
    """Another session (a second tab or device) is active for this participant."""

    code = "session_active"


class SessionEnded(SessionConflict):
    """This connection's session was taken over (another tab, another server) or ended."""

    code = "session_ended"


class NotAuthenticated(AppError):  # noqa: N818
    """No valid participant link cookie, or no dashboard session."""

    status_code = 401
    code = "unauthenticated"


class InvalidInput(AppError):  # noqa: N818
    status_code = 422
    code = "invalid_input"


class Forbidden(AppError):  # noqa: N818
    status_code = 403
    code = "forbidden"


class TrainingPending(Conflict):
    """The policy this phase needs is still being trained; the browser shows a wait screen."""

    code = "training_pending"
