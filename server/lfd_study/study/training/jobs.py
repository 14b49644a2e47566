"""Training and evaluation jobs: enqueued per dataset and per weights file, and the policy
and evaluation rows they produce.

Identical datasets share one training job and identical weights one evaluation job (the
dedupe keys below); a condition that asks for a dataset already trained gets policy rows
sharing the weights at once. Evaluation is always on the held-out set the simulator
defines (:data:`lfd_study.sim.initial_states.HELD_OUT_SET`).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from lfd_study.db.models import Evaluation, Job, JobKind, JobStatus, Policy
from lfd_study.sim.initial_states import HELD_OUT_SET, HELD_OUT_SIZE
from lfd_study.study import repository as repo
from lfd_study.study.errors import Conflict
from lfd_study.study.kernel.audit import audit
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.training.queue import EVALUATE_PRIORITY, TRAIN_PRIORITY, insert_job, requeue


def request_evaluation(session: Session, policy: Policy, *, actor: str) -> tuple[Job, bool]:
    """An experimenter asks for a policy's evaluation (audited); returns (job, queued).

    Evaluation is deterministic (fixed held-out states, a deterministic policy), so a
    complete evaluation is not repeated (:class:`Conflict`). A failed job, or a done one
    whose rows are missing, is queued again; a missing job is created.
    """
    done = repo.evaluation_count(session, policy.id)
    if done >= HELD_OUT_SIZE:
        raise Conflict(f"policy {policy.id} is already evaluated on all {done} held-out states")
    job = enqueue_evaluation(session, [policy])
    queued = job.status == JobStatus.QUEUED
    if job.status == JobStatus.FAILED or (job.status == JobStatus.DONE and done == 0):
        requeue(job)
        queued = True
    participant = repo.get_participant(session, policy.participant_id)
    audit(
        session,
        actor,
        "policy.evaluate",
        study_id=participant.study_id if participant else None,
        participant_id=policy.participant_id,
        policy_id=policy.id,
        job_id=job.id,
    )
    session.flush()
    return job, queued


def evaluation_complete(session: Session, policy_id: int) -> bool:
    """Whether the policy has a result for every state of the held-out set."""
    return repo.evaluation_count(session, policy_id) >= HELD_OUT_SIZE


def _with_retry_rule(session: Session, job: Job, participant_id: int) -> Job:
    """A new job's attempts and back-off, as the participant's protocol sets them."""
    participant = repo.get_participant(session, participant_id)
    study = repo.get_study(session, participant.study_id) if participant else None
    if study is not None:
        rule = study_protocol(study).settings.jobs
        job.max_attempts, job.retry_backoff_s = rule.max_attempts, rule.backoff_s
    return job


def _merge_targets(job: Job, targets: list[dict[str, Any]]) -> list[dict[str, Any]]:
    have = {(t["condition"], t["n_demos"]) for t in job.payload.get("targets", [])}
    return [t for t in targets if (t["condition"], t["n_demos"]) not in have]


def enqueue_training(
    session: Session,
    *,
    study_id: int,
    participant_id: int,
    dataset_sha256: str,
    trajectory_ids: list[int],
    preset: str,
    seed: int,
    targets: list[dict[str, Any]],
) -> Job:
    key = f"train:{participant_id}:{dataset_sha256}"
    job = repo.job_by_key(session, key, lock=True)
    if job is None:
        job = insert_job(
            session,
            _with_retry_rule(session, Job(
                kind=JobKind.TRAIN_POLICY,
                dedupe_key=key,
                study_id=study_id,
                participant_id=participant_id,
                priority=TRAIN_PRIORITY,
                payload={
                    "participant_id": participant_id,
                    "dataset_sha256": dataset_sha256,
                    "trajectory_ids": trajectory_ids,
                    "preset": preset,
                    "seed": seed,
                    "targets": targets,
                },
            ), participant_id),
        )  # fmt: skip
    missing = _merge_targets(job, targets)
    if not missing:
        return job
    if job.status == JobStatus.DONE:
        _policies_from_done_job(session, job, missing)
    else:
        job.payload = {**job.payload, "targets": [*job.payload["targets"], *missing]}
        if job.status == JobStatus.FAILED:
            requeue(job)
    session.flush()
    return job


def _policies_from_done_job(session: Session, job: Job, targets: list[dict[str, Any]]) -> None:
    """Another condition asked for a dataset already trained: share the weights."""
    model = session.scalars(select(Policy).where(Policy.job_id == job.id).limit(1)).one()
    new = create_policies(
        session,
        job,
        model.weights_sha256,
        model.training_metrics,
        model.code_version,
        targets,
        legacy_path=model.weights_path,
    )
    job.payload = {**job.payload, "targets": [*job.payload["targets"], *targets]}
    after_policies(session, job, new)


def create_policies(
    session: Session,
    job: Job,
    weights_sha256: str,
    metrics: dict[str, Any],
    code_version: str,
    targets: list[dict[str, Any]],
    *,
    legacy_path: str | None = None,
) -> list[Policy]:
    """Policy rows for `targets` over stored weights (`legacy_path`: a pre-0400 file)."""
    payload = job.payload
    out = []
    for target in targets:
        existing = repo.policy_for(
            session, payload["participant_id"], target["condition"], target["n_demos"]
        )
        if existing is not None:
            continue
        policy = Policy(
            participant_id=payload["participant_id"],
            condition=target["condition"],
            iteration=target["iteration"],
            n_demos=target["n_demos"],
            dataset_sha256=payload["dataset_sha256"],
            trajectory_ids=payload["trajectory_ids"],
            preset=payload["preset"],
            weights_path=legacy_path,
            weights_sha256=weights_sha256,
            training_metrics=metrics,
            code_version=code_version,
            job_id=job.id,
        )
        session.add(policy)
        out.append(policy)
    session.flush()
    return out


def after_policies(session: Session, job: Job, policies: list[Policy]) -> None:
    wanted = {(t["condition"], t["n_demos"]) for t in job.payload["targets"] if t.get("evaluate")}
    to_evaluate = [p for p in policies if (p.condition, p.n_demos) in wanted]
    if to_evaluate:
        enqueue_evaluation(session, to_evaluate)


def enqueue_evaluation(session: Session, policies: list[Policy]) -> Job:
    """Evaluate policies (sharing weights) on the held-out set; one job per weights file."""
    first = policies[0]
    key = f"eval:{first.participant_id}:{first.weights_sha256}:{HELD_OUT_SET}"
    job = repo.job_by_key(session, key, lock=True)
    ids = [p.id for p in policies]
    if job is None:
        return insert_job(
            session,
            _with_retry_rule(session, Job(
                kind=JobKind.EVALUATE_POLICY,
                dedupe_key=key,
                study_id=None,
                participant_id=first.participant_id,
                priority=EVALUATE_PRIORITY,
                payload={
                    "participant_id": first.participant_id,
                    "policy_ids": ids,
                    "weights_sha256": first.weights_sha256,
                    "weights_path": first.weights_path,
                    "preset": first.preset,
                    "evaluation_set": HELD_OUT_SET,
                },
            ), first.participant_id),
        )  # fmt: skip
    missing = [i for i in ids if i not in job.payload["policy_ids"]]
    if missing:
        if job.status == JobStatus.DONE:
            _copy_evaluations(session, job, missing)
        job.payload = {**job.payload, "policy_ids": [*job.payload["policy_ids"], *missing]}
        session.flush()
    return job


def _copy_evaluations(session: Session, job: Job, policy_ids: list[int]) -> None:
    source = job.payload["policy_ids"][0]
    rows = session.scalars(select(Evaluation).where(Evaluation.policy_id == source)).all()
    for pid in policy_ids:
        for row in rows:
            session.add(
                Evaluation(
                    policy_id=pid,
                    evaluation_set=row.evaluation_set,
                    state_index=row.state_index,
                    success=row.success,
                    steps=row.steps,
                    job_id=job.id,
                )
            )
    session.flush()
