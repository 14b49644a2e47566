"""What the app holds for its lifetime, as one typed object on ``app.state.services``.

Made in the app's lifespan from its settings (no import-time globals): the database, the
one database thread's `run_sync`, the hub of live teleop sockets and their store, and the
runtime that runs robot rollouts. Routes reach it through ``deps.ServicesDep``; the
WebSocket endpoint and the dashboard through :func:`services_of`.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.connection import Hub
from lfd_study.api.ws.step_store import StudyTeleopStore, participant_id_for_token
from lfd_study.study.robots import SimRuntime
from lfd_study.study.rollouts import RobotRolloutRuntime
from lfd_study.study.training.registry import load_backend

RunSync = Callable[..., Awaitable[Any]]


@dataclass(frozen=True)
class AppServices:
    db_engine: Engine
    session_factory: sessionmaker[Session]
    #: Runs a blocking call on the database thread (the sockets' step batches and episodes).
    run_sync: RunSync
    hub: Hub
    teleop_store: StudyTeleopStore
    #: Robot rollouts: the supervisor for watch/practice, θ_k for RC rollouts.
    runtime: RobotRolloutRuntime

    def participant_id_for_token(self, token: str) -> int:
        """The participant a link token belongs to (404 for an unknown one)."""
        return participant_id_for_token(self.session_factory, token)


def make_rollout_runtime(backend_spec: str) -> RobotRolloutRuntime:
    """The study's own runtime over the named learning backend."""
    return SimRuntime(load_backend(backend_spec))


def services_of(app: FastAPI) -> AppServices:
    """The running app's services (set by its lifespan)."""
    services: AppServices = app.state.services
    return services
