"""One handler renders every expected error; nothing expected is ever a 500."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from lfd_study.study.errors import AppError, InvalidInput

log = logging.getLogger(__name__)


class ErrorBody(BaseModel):
    """The body of every non-2xx answer."""

    detail: str
    #: The error's class name (kept for older clients).
    error: str
    #: The error's stable name, the same as a WebSocket error message's (`AppError.code`).
    code: str


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AppError)
    async def app_error(request: Request, exc: AppError) -> JSONResponse:
        return JSONResponse(
            status_code=exc.status_code,
            content=ErrorBody(
                detail=exc.message, error=type(exc).__name__, code=exc.code
            ).model_dump(),
        )

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        where = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or "request"
        return JSONResponse(
            status_code=422,
            content=ErrorBody(
                detail=f"{where}: {first.get('msg')}"[:300],
                error="ValidationError",
                code=InvalidInput.code,
            ).model_dump(),
        )
