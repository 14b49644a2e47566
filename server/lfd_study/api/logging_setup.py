"""Logging configured once, by the process entry point; participant tokens never logged."""

from __future__ import annotations

import logging
import re

_TOKEN_PATH = re.compile(r"/p/[^/?\s\"]+")


def redact(text: str) -> str:
    """Hide the secret part of participant links (`/p/<token>` → `/p/…`)."""
    return _TOKEN_PATH.sub("/p/…", text)


class RedactTokens(logging.Filter):
    """Strip participant tokens from any record (uvicorn's access log included)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(
                redact(a) if isinstance(a, str) else a
                for a in (record.args if isinstance(record.args, tuple) else (record.args,))
            )
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def configure_logging(level: str = "info") -> None:
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    token_filter = RedactTokens()
    for name in ("uvicorn", "uvicorn.access", "uvicorn.error", "lfd_study"):
        logging.getLogger(name).addFilter(token_filter)
    for handler in logging.getLogger().handlers:
        handler.addFilter(token_filter)
