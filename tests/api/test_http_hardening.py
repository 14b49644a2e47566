"""HTTP hardening: headers on every page and route, body bounds that follow the schemas,
links that ignore a forged Host, forwarded headers believed only from trusted proxies."""

from __future__ import annotations

import contextlib
import json
import re
import struct
from collections.abc import Iterator

import cv2
import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from api.live import FRONTEND_DIST, LiveServer, free_port, start_uvicorn, stop_uvicorn
from api.test_admin_security import AdminEnv, admin_env, admin_routes, fast_hasher, login
from lfd_study.api import limits
from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.http_headers import CONTENT_SECURITY_POLICY
from lfd_study.api.settings import ApiSettings
from lfd_study.study.protocol_items import TextItem

__all__ = ["admin_env", "fast_hasher"]


def _page_paths(env: AdminEnv) -> list[str]:
    """Every GET path the app routes (admin API included), with ids that exist."""
    paths = {
        "/",
        "/app/",
        "/app/some/stale/url",
        "/admin",
        "/favicon.ico",
        "/api/participant/state",
    }
    paths.add(f"/p/{env.participant_token}")
    for method, path in admin_routes(env.app):
        if method == "GET":
            paths.add(re.sub(r"\{study_id\}", str(env.study_id), path))
    return sorted(re.sub(r"\{[^}]+\}", "1", p) for p in paths)


def test_every_page_and_route_sends_the_security_headers(admin_env: AdminEnv) -> None:
    settings = admin_env.app.state.settings.model_copy(update={"frontend_dist": FRONTEND_DIST})
    assert (FRONTEND_DIST / "index.html").is_file(), "build the frontend first (make frontend)"
    app = create_app(settings)
    with TestClient(app) as client:
        login(client)
        client.get(f"/p/{admin_env.participant_token}", follow_redirects=False)
        seen = 0
        for path in _page_paths(admin_env):
            r = client.get(path, follow_redirects=False)
            assert r.status_code < 500, (path, r.status_code, r.text[:200])
            h = r.headers
            assert h["x-content-type-options"] == "nosniff", path
            assert h["x-frame-options"] == "DENY", path
            assert h["referrer-policy"] == "no-referrer", path
            csp = h["content-security-policy"]
            assert "frame-ancestors 'none'" in csp or "script-src 'none'" in csp, path
            if path.startswith("/api/"):
                assert "no-store" in h["cache-control"], path
            seen += 1
        assert seen >= 20
        # The participant's place and the experimenter's progress: never from a disk cache.
        assert client.get("/api/participant/state").headers["cache-control"] == "no-store"
        progress = client.get(f"/api/admin/studies/{admin_env.study_id}/progress")
        assert progress.status_code == 200
        assert progress.headers["cache-control"] == "no-store"
        assert client.get("/app/").headers["content-security-policy"] == CONTENT_SECURITY_POLICY


def test_favicon_is_a_real_icon(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        r = client.get("/favicon.ico")
    assert r.status_code == 200
    assert r.headers["content-type"] == "image/x-icon"
    reserved, kind, count = struct.unpack("<HHH", r.content[:6])
    assert (reserved, kind, count) == (0, 1, 1)
    width, height, *_rest, size, offset = struct.unpack("<BBBBHHII", r.content[6:22])
    image = cv2.imdecode(np.frombuffer(r.content[offset : offset + size], np.uint8), -1)
    assert image.shape[:2] == (height, width) == (32, 32)
    assert image[..., 3].max() == 255  # something is drawn


def test_enrolment_links_ignore_a_forged_host(admin_env: AdminEnv) -> None:
    public = "https://study.lab.example/lfd"
    app = create_app(admin_env.app.state.settings.model_copy(update={"public_base_url": public}))
    with TestClient(app) as client:
        csrf = login(client)
        r = client.post(
            f"/api/admin/studies/{admin_env.study_id}/participants",
            json={"n": 1},
            headers={"X-CSRF-Token": csrf, "Host": "evil.example", "X-Forwarded-Host": "evil"},
        )
    assert r.status_code == 200, r.text
    (enrolled,) = r.json()["enrolled"]
    assert enrolled["link"].startswith(public + "/p/")
    assert "evil" not in enrolled["link"]
    assert "evil" not in enrolled["qr_svg"]


def test_body_bounds_follow_the_schemas(admin_env: AdminEnv) -> None:
    # The protocol lets a free-text item be this long; the API must carry it.
    assert TextItem.model_fields["max_length"].metadata  # the protocol bounds it...
    protocol_max = max(
        getattr(m, "le", 0) or 0 for m in TextItem.model_fields["max_length"].metadata
    )
    assert protocol_max <= limits.MAX_ANSWER_TEXT_CHARS
    # Two answers at the protocol's limit in a 3-byte script, each escaped worst case,
    # pass the bound (the engine then judges the phase: 409 here, not 413).
    worst = "\u20ac" * limits.MAX_ANSWER_TEXT_CHARS
    body = {
        "phase_index": 0,
        "answers": [{"item_id": "a", "text": worst}, {"item_id": "b", "text": "\x01" * 20_000}],
    }
    raw = json.dumps(body, ensure_ascii=True).encode()
    assert len(raw) > limits.MAX_BODY_BYTES  # over the old single bound
    with TestClient(admin_env.app) as client:
        client.get(f"/p/{admin_env.participant_token}", follow_redirects=False)
        r = client.post(
            "/api/participant/questionnaire",
            content=raw,
            headers={"content-type": "application/json"},
        )
        assert r.status_code not in (413, 422), r.text[:300]
        # The schema bounds the texts together, with a message that says so.
        many = {
            "phase_index": 0,
            "answers": [{"item_id": f"i{i}", "text": "x" * 20_000} for i in range(11)],
        }
        r = client.post("/api/participant/questionnaire", json=many)
        assert r.status_code == 422
        assert "characters together" in r.text
        # Past the route's bound: 413 before anything is parsed.
        too_big = (
            b'{"phase_index": 0, "answers": [], "x": "'
            + b"y" * (limits.QUESTIONNAIRE_MAX_BODY_BYTES)
            + b'"}'
        )
        r = client.post(
            "/api/participant/questionnaire",
            content=too_big,
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 413
        # Elsewhere the small default bound holds.
        r = client.post(
            "/api/participant/consent",
            content=b"{" + b" " * limits.MAX_BODY_BYTES + b"}",
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 413


def _chunks(total: int, size: int = 8192) -> Iterator[bytes]:
    yield b'{"phase_index": 0, "version": "'
    sent = 0
    while sent < total:
        yield b"z" * size
        sent += size
    yield b'", "agree": true}'


def test_a_chunked_body_over_the_bound_gets_413(server: LiveServer) -> None:
    """Through uvicorn for real: no Content-Length, the body arrives in pieces."""
    c = server.client(server.tokens[0])
    r = c.post(
        "/api/participant/consent",
        content=_chunks(2 * limits.MAX_BODY_BYTES),
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 413
    assert r.json()["error"] == "TooLarge"
    # A small chunked body still reaches the route (and is judged there, not by the bound).
    r = server.client(server.tokens[0]).post(
        "/api/participant/consent",
        content=_chunks(10, size=10),
        headers={"content-type": "application/json"},
    )
    assert r.status_code not in (400, 413), r.text


@contextlib.contextmanager
def _served(settings: ApiSettings) -> Iterator[tuple[str, FastAPI]]:
    """The app behind the product's own uvicorn configuration, on a free port."""
    port = free_port()
    app = create_app(settings)
    running = start_uvicorn(app, port)
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        stop_uvicorn(*running)


@pytest.mark.parametrize("trusted", [False, True])
def test_forwarded_for_is_believed_only_from_trusted_proxies(
    admin_env: AdminEnv, trusted: bool
) -> None:
    settings = admin_env.app.state.settings.model_copy(
        update={"trusted_proxies": ["127.0.0.1"] if trusted else []}
    )
    with _served(settings) as (url, app):
        app.state.admin_client_limiter = auth.ClientLimiter(max_failures=3)
        with httpx.Client(base_url=url, timeout=30) as client:
            codes = []
            for i in range(5):
                r = client.post(
                    "/api/admin/login",
                    json={"username": f"nobody{i}", "password": "wrong password"},
                    headers={"X-Forwarded-For": f"203.0.113.{i + 1}"},
                )
                codes.append(r.status_code)
    if trusted:
        # Each forwarded address is its own client behind a trusted proxy.
        assert codes == [401] * 5
    else:
        # A client cannot pick a fresh address per attempt: the peer address is counted.
        assert codes == [401, 401, 401, 429, 429]
