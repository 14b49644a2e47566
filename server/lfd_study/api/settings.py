"""Web-server settings, read from `LFD_*` environment variables (pydantic-settings).

Made once by the CLI (or a test) and passed to `create_app`; nothing reads the environment
at import time.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

REPO_ROOT = Path(__file__).resolve().parents[3]


class ApiSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="LFD_", extra="ignore")

    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; default: the SQLite file under ./data"
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    #: Origins allowed to open the teleop socket; empty means "same host as the request".
    allowed_origins: list[str] = Field(default_factory=list)
    #: The address participants reach the app at, e.g. "https://study.lab.example"; links
    #: and QR codes are built from it, never from the request's Host header (which any
    #: client may forge). Unset: "http://{host}:{port}".
    public_base_url: str | None = Field(default=None, pattern=r"^https?://[^/?#]+(/[^?#]*)?$")
    #: Addresses of reverse proxies whose X-Forwarded-For/-Proto headers are believed
    #: (the per-address login limit keys on the client address). Empty: none are.
    trusted_proxies: list[str] = Field(default_factory=list)
    #: Mark cookies Secure (set when served behind TLS).
    cookie_secure: bool = False
    cookie_name: str = "lfd_participant"
    frontend_dist: Path = REPO_ROOT / "frontend" / "dist"
    #: Largest WebSocket message the app accepts (the protocol's own limit is lower).
    ws_max_message_bytes: int = Field(default=4096, ge=256, le=1_048_576)
    #: Steps are committed in batches at most this far apart (RELIABILITY.md: 100–250 ms).
    commit_interval_s: float = Field(default=0.2, gt=0, le=1.0)
    #: Visits of a self-enrolling study link per client address and minute (in memory).
    recruitment_visits_per_minute: int = Field(default=30, ge=1, le=10_000)
    #: An abandoned episode (its socket gone, nobody back) keeps its live world this long,
    #: so a reload or reconnect resumes it exactly; then the world is dropped (its steps are
    #: stored: a later return rebuilds it from the last stored state).
    live_episode_ttl_s: float = Field(default=600.0, gt=0)
    #: Threads that run the routes' blocking work (AnyIO's default limiter, 40 unless set).
    #: At most half of them (and no more than the connection pool spares) may be inside a
    #: request's unit of work at once; the rest wait on the event loop (`deps.gate_size`).
    request_threads: int = Field(default=40, ge=2, le=1000)
    #: Bearer token for `/metrics`. Unset: only loopback clients that came through no proxy
    #: may scrape it (see docs/operations.md).
    metrics_token: str | None = Field(default=None, min_length=16)
    #: "text" (human-readable lines) or "json" (one object a line, with request/session ids).
    log_format: str = Field(default="text", pattern="^(text|json)$")
    log_level: str = "info"
    #: Learner behind RC rollouts and training: "torch" (the paper's CNN) or "feature_ridge".
    learning_backend: str = "torch"
    #: This host's cache of policy weights (they are stored in the database and fetched by
    #: content hash, so hosts share no directory).
    policy_dir: Path = Path("data") / "policies"

    def participant_base_url(self) -> str:
        """Where enrolment links point: the configured public address, else host and port."""
        if self.public_base_url:
            return self.public_base_url.rstrip("/")
        return f"http://{self.host}:{self.port}"
