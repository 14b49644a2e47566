"""What a simulated study reports while and after it runs: job progress and the success table.

Read from the database only, so `lfd-study simulate` prints the same figures an analyst
would get from the store.
"""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Evaluation, Job, JobStatus, Participant, Policy

#: Called with (jobs done, jobs in all, what the running ones are doing).
JobsHook = Callable[[int, int, str], None]


def report_jobs(factory: sessionmaker[Session], hook: JobsHook | None) -> None:
    """Tell `hook` how many jobs are done, how many exist, and what the running ones do."""
    if hook is None:
        return
    with unit_of_work(factory) as s:
        rows = s.execute(select(Job.status, Job.kind, Job.progress)).all()
    done = sum(1 for status, _, _ in rows if status == JobStatus.DONE)
    running = [
        f"{kind.value}: epoch {(prog or {}).get('epoch', '-')}"
        for status, kind, prog in rows
        if status == JobStatus.RUNNING
    ]
    hook(done, len(rows), "; ".join(running))


def success_table(session: Session, study_id: int) -> dict[str, dict[str, dict[int, float]]]:
    """Success rate on the held-out set per participant code, condition and n_demos."""
    rows = session.execute(
        select(Participant.code, Policy.condition, Policy.n_demos, Evaluation.success)
        .join(Policy, Policy.participant_id == Participant.id)
        .join(Evaluation, Evaluation.policy_id == Policy.id)
        .where(Participant.study_id == study_id)
    ).all()
    counts: dict[tuple[str, str, int], list[int]] = {}
    for code, condition, n, success in rows:
        counts.setdefault((code, condition, n), []).append(int(success))
    table: dict[str, dict[str, dict[int, float]]] = {}
    for (code, condition, n), values in sorted(counts.items()):
        table.setdefault(code, {}).setdefault(condition, {})[n] = sum(values) / len(values)
    return table
