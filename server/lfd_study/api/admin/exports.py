"""Downloads from the dashboard: the CSV bundle, a SQLite copy, a SQL dump, a policy.

Each is built into a private temporary directory (never a path the user chose), recorded in
the audit log, then streamed in chunks and deleted. The CSVs, the data dictionary and the
SQLite copy are the store's own export (`lfd_study.analysis.export`): one study, scrubbed of
other studies and of secrets — link-token hashes, client info, and every table it does not
know, which includes the dashboard's accounts, sessions and login attempts.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sqlite3
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.admin import repository as repo
from lfd_study.api.admin.auth import AdminIdentity
from lfd_study.sim.initial_states import HELD_OUT_SET
from lfd_study.study import repository as study_repo
from lfd_study.study.errors import Conflict, NotFound
from lfd_study.study.kernel.audit import audit
from lfd_study.study.kernel.context import get_study
from lfd_study.study.training.weights import DEFAULT_STORE, WeightsMissingError

CHUNK = 1 << 16
#: The name under which the store's exporter writes its SQLite copy.
SQLITE_NAME = "study.sqlite3"


@dataclass
class Download:
    """A finished file in its own temporary directory; `chunks()` streams and removes it."""

    path: Path
    filename: str
    media_type: str
    workdir: Path

    def chunks(self) -> Iterator[bytes]:
        try:
            with self.path.open("rb") as fh:
                while chunk := fh.read(CHUNK):
                    yield chunk
        finally:
            self.cleanup()

    def cleanup(self) -> None:
        shutil.rmtree(self.workdir, ignore_errors=True)


@contextlib.contextmanager
def _workdir() -> Iterator[Path]:
    """A temporary directory that is removed unless the caller took ownership."""
    path = Path(tempfile.mkdtemp(prefix="lfd-export-"))
    try:
        yield path
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise


def _store_export(
    session: Session,
    factory: sessionmaker[Session],
    study_id: int,
    out: Path,
    opt_in: tuple[str, ...] = (),
) -> list[Path]:
    """Run the store's exporter (`lfd_study.analysis.export`) into `out`.

    The exporter reads its own snapshot and takes no write lock. On SQLite every
    transaction of the request's session begins IMMEDIATE, so the request's transaction
    (opened by the session guard's reads) is ended first: holding the write lock through
    the export would stall every participant's step commits behind it.
    """
    from lfd_study.analysis import export as store_export

    get_study(session, study_id)
    session.commit()
    return store_export.export_study(factory, study_id, out, opt_in=opt_in)


def _export_in(
    work: Path,
    session: Session,
    factory: sessionmaker[Session],
    study_id: int,
    opt_in: tuple[str, ...] = (),
) -> Path:
    out = work / f"study_{study_id}"
    _store_export(session, factory, study_id, out, opt_in)
    return out


def csv_bundle(
    session: Session,
    admin: AdminIdentity,
    factory: sessionmaker[Session],
    study_id: int,
    *,
    interaction_log: bool = False,
) -> Download:
    """The store's CSV export (one CSV per table, the data dictionary and the
    ``datapackage.json`` describing them), zipped; the interaction log only when asked."""
    opt_in = ("interaction_events",) if interaction_log else ()
    with _workdir() as work:
        out = _export_in(work, session, factory, study_id, opt_in)
        target = work / f"study_{study_id}_csv.zip"
        files = sorted(p for p in out.iterdir() if p.suffix in (".csv", ".json"))
        with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for path in files:
                zf.write(path, f"study_{study_id}/{path.name}")
        shutil.rmtree(out)
        audit(
            session,
            admin.actor,
            "export.csv",
            study_id=study_id,
            files=[p.name for p in files],
            bytes=target.stat().st_size,
        )
        return Download(target, target.name, "application/zip", work)


def sqlite_copy(
    session: Session, admin: AdminIdentity, factory: sessionmaker[Session], study_id: int
) -> Download:
    """The store's SQLite copy of the study (backup API, scrubbed of other studies and of
    secrets: token hashes, client info and the dashboard's account tables)."""
    with _workdir() as work:
        out = _export_in(work, session, factory, study_id)
        target = work / f"study_{study_id}.sqlite3"
        os.replace(out / SQLITE_NAME, target)
        shutil.rmtree(out)
        audit(session, admin.actor, "export.sqlite", study_id=study_id, bytes=target.stat().st_size)
        return Download(target, target.name, "application/vnd.sqlite3", work)


def sql_dump(
    session: Session, admin: AdminIdentity, factory: sessionmaker[Session], study_id: int
) -> Download:
    """A SQL dump (sqlite3's iterdump) of the same scrubbed copy."""
    with _workdir() as work:
        out = _export_in(work, session, factory, study_id)
        target = work / f"study_{study_id}.sql"
        conn = sqlite3.connect(out / SQLITE_NAME)
        try:
            with target.open("w", encoding="utf-8") as fh:
                for line in conn.iterdump():
                    fh.write(f"{line}\n")
        finally:
            conn.close()
        shutil.rmtree(out)
        audit(
            session, admin.actor, "export.sql_dump", study_id=study_id, bytes=target.stat().st_size
        )
        return Download(target, target.name, "application/sql", work)


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def policy_bundle(session: Session, admin: AdminIdentity, policy_id: int) -> Download:
    """A policy's weights and everything needed to know what they are, zipped."""
    policy = repo.get_policy(session, policy_id)
    if policy is None:
        raise NotFound(f"policy {policy_id} does not exist")
    participant = study_repo.get_participant(session, policy.participant_id)
    assert participant is not None
    study = get_study(session, participant.study_id)
    stats = repo.evaluation_stats(session, [policy.id]).get(policy.id, (0, 0))
    metadata = {
        "policy_id": policy.id,
        "study_id": study.id,
        "protocol": study.protocol_name,
        "protocol_sha256": study.protocol_sha256,
        "participant": participant.code,
        "condition": policy.condition,
        "iteration": policy.iteration,
        "n_demos": policy.n_demos,
        "preset": policy.preset,
        "dataset_sha256": policy.dataset_sha256,
        "trajectory_ids": policy.trajectory_ids,
        "weights_sha256": policy.weights_sha256,
        "training_metrics": policy.training_metrics,
        "code_version": policy.code_version,
        "created_at": policy.created_at.isoformat(),
        "evaluation": {"set": HELD_OUT_SET, "evaluated": stats[0], "successes": stats[1]},
    }
    with _workdir() as work:
        target = work / f"policy_{policy.id}_{participant.code}_{policy.condition}.zip"
        with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("metadata.json", json.dumps(_jsonable(metadata), indent=2) + "\n")
            try:
                zf.writestr("weights.policy", DEFAULT_STORE.get(session, policy.weights_sha256))
            except WeightsMissingError:
                if not (policy.weights_path and Path(policy.weights_path).is_file()):
                    raise Conflict(
                        f"the weights of policy {policy.id} are not stored (a pre-0400 row "
                        "whose file is on another host)"
                    ) from None
                zf.write(policy.weights_path, "weights.policy")
        audit(
            session,
            admin.actor,
            "export.policy",
            study_id=study.id,
            participant_id=participant.id,
            policy_id=policy.id,
        )
        return Download(target, target.name, "application/zip", work)
