"""Training requests: which demonstrations a policy (condition, n_demos) is trained on.

The phase machine asks for policies at the protocol's checkpoints; a request names the
dataset (the first n kept demos feeding the condition) and the training seed, and leaves
the rest to the queue.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Job,
    Trajectory,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    InvalidInput,
)
from lfd_study.study.kernel.audit import (
    canonical_json,
    sha256_hex,
)
from lfd_study.study.kernel.context import (
    context_of,
    get_participant,
)
from lfd_study.study.protocol import (
    CONDITIONS,
)
from lfd_study.study.training.jobs import enqueue_training


def dataset_for(
    session: Session, participant_id: int, condition: str, n_demos: int
) -> list[Trajectory]:
    """The first `n_demos` kept demonstrations feeding `condition`, in collection order."""
    demos = [t for t in repo.kept_demos(session, participant_id) if condition in t.conditions]
    if len(demos) < n_demos:
        raise InvalidInput(
            f"participant {participant_id} has {len(demos)} {condition} demos, not {n_demos}"
        )
    return demos[:n_demos]


def request_training(
    session: Session, participant_id: int, targets: Sequence[tuple[str, int]]
) -> list[Job]:
    """Ask for policies (condition, n_demos); identical datasets share one training job.

    Idempotent: a policy that exists, or a job already queued for the same dataset, is
    reused. A job already done for the same dataset yields the policy row at once.
    """
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    checkpoints = ctx.protocol.training_checkpoints()
    evaluate_at = ctx.protocol.evaluation_points()
    preset = ctx.protocol.settings.policy_preset
    by_dataset: dict[str, tuple[list[int], list[dict[str, Any]]]] = {}
    for condition, n in targets:
        if condition not in CONDITIONS:
            raise InvalidInput(f"unknown condition {condition!r}")
        if repo.policy_for(session, participant_id, condition, n) is not None:
            continue
        ids = [t.id for t in dataset_for(session, participant_id, condition, n)]
        sha = sha256_hex(canonical_json({"trajectories": ids, "preset": preset}))
        points = checkpoints.get(condition, ())
        iteration = points.index(n) if n in points else len(points)
        target = {
            "condition": condition,
            "n_demos": n,
            "iteration": iteration,
            "evaluate": n in evaluate_at.get(condition, ()),
        }
        by_dataset.setdefault(sha, (ids, []))[1].append(target)
    out: list[Job] = []
    for sha, (ids, wanted) in by_dataset.items():
        job = enqueue_training(
            session,
            study_id=ctx.study.id,
            participant_id=participant_id,
            dataset_sha256=sha,
            trajectory_ids=ids,
            preset=preset,
            seed=ctx.study.seed * 1000 + participant.enrol_seq,
            targets=wanted,
        )
        out.append(job)
    return out
