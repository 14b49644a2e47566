"""Participant links: the token becomes an HttpOnly, SameSite cookie, leaves the URL, and
never reaches a log line; any URL under /app/ serves the app, which asks the server where
the participant is."""

from __future__ import annotations

import logging

import pytest

from api.live import REPO_ROOT, LiveServer
from lfd_study.api.logging_setup import RedactTokens, redact


def test_link_sets_a_strict_http_only_cookie(server: LiveServer) -> None:
    c = server.client()
    r = c.get(f"/p/{server.tokens[0]}", follow_redirects=False)
    assert r.status_code == 303
    assert r.headers["location"] == "/app/"
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie
    assert "samesite=strict" in cookie
    assert r.headers["referrer-policy"] == "no-referrer"
    assert len(server.tokens[0]) >= 43  # 32 random bytes, URL-safe base64: 256 bits


@pytest.mark.skipif(
    not (REPO_ROOT / "frontend" / "dist" / "index.html").is_file(), reason="frontend not built"
)
def test_stale_app_urls_serve_the_app(server: LiveServer) -> None:
    c = server.client(server.tokens[0])
    for path in ("/app/", "/app/teleop/3", "/app/label?t=9"):
        r = c.get(path)
        assert r.status_code == 200
        assert "<!doctype html>" in r.text.lower()
    assert c.get("/", follow_redirects=False).headers["location"] == "/app/"


def test_tokens_are_redacted_from_log_records() -> None:
    token = "c2LXcJvtYASAP83XTbiVr0uWGUUJc4RnsvFrGCW5PWo"
    assert token not in redact(f'"GET /p/{token} HTTP/1.1" 303')
    record = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:1", "GET", f"/p/{token}", "1.1", 303),
        None,
    )
    assert RedactTokens().filter(record)
    assert token not in record.getMessage()
    assert "/p/…" in record.getMessage()
