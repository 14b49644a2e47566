"""The study as the HTTP routes hold it: the session factory and the rollout runtime."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.study import engine


@dataclass(frozen=True)
class WebServices:
    """What the routes need besides the request's session (the `EngineDep`)."""

    session_factory: sessionmaker[Session]
    runtime: engine.RolloutRuntime


def make_rollout_runtime(backend_spec: str) -> engine.RolloutRuntime:
    """The study's own runtime: supervisor for watch/practice, θ_k for RC rollouts."""
    from lfd_study.study.backends import load_backend
    from lfd_study.study.runtime import SimRuntime

    return SimRuntime(load_backend(backend_spec))
