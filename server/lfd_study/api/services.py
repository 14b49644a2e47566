"""What the app holds for its lifetime, as one typed object on ``app.state.services``.

Made in the app's lifespan from its settings (no import-time globals): the database, its
lanes (`db.lanes`: the interactive `run_sync`, the bulk lane of the group commit), the hub
of live teleop sockets and their store, the metrics, and the runtime that runs robot
rollouts. Routes reach it through ``deps.ServicesDep``; the
WebSocket endpoint and the dashboard through :func:`services_of`.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.live_watch import LiveWatch
from lfd_study.api.metrics import Metrics
from lfd_study.api.ws.group_commit import GroupCommitter
from lfd_study.api.ws.hub import Hub
from lfd_study.api.ws.step_store import StudyTeleopStore, participant_id_for_token
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.study.robots import SimRuntime
from lfd_study.study.rollouts import RobotRolloutRuntime
from lfd_study.study.training.registry import load_backend
from lfd_study.study.training.weights import LocalWeights

RunSync = Callable[..., Awaitable[Any]]


@dataclass(frozen=True)
class AppServices:
    db_engine: Engine
    session_factory: sessionmaker[Session]
    #: Runs a short blocking unit of work on the database's interactive lane (an episode's
    #: start and finish, a token lookup), ahead of any queued group commit.
    run_sync: RunSync
    lanes: DatabaseLanes
    hub: Hub
    #: Pushes pauses, resumes, withdrawals and take-overs to this server's open pages.
    watch: LiveWatch
    committer: GroupCommitter
    teleop_store: StudyTeleopStore
    metrics: Metrics
    #: Robot rollouts: the supervisor for watch/practice, θ_k for RC rollouts.
    runtime: RobotRolloutRuntime
    #: Requests inside a unit of work at once (`deps.get_session`, `deps.gate_size`).
    db_gate: asyncio.Semaphore

    def participant_id_for_token(self, token: str) -> int:
        """The participant a link token belongs to (404 for an unknown one)."""
        return participant_id_for_token(self.session_factory, token)


def make_rollout_runtime(
    backend_spec: str, factory: sessionmaker[Session], weights_dir: Path
) -> SimRuntime:
    """The study's own runtime over the named learning backend, loaded when first needed;
    the policies' weights come from the database through this host's cache in
    `weights_dir`."""
    return SimRuntime(
        functools.partial(load_backend, backend_spec), LocalWeights(factory, weights_dir)
    )


def services_of(app: FastAPI) -> AppServices:
    """The running app's services (set by its lifespan)."""
    services: AppServices = app.state.services
    return services
