"""Synthetic participants complete the pilot through the engine with real jobs; the export
reproduces every participant's success and guards its text cells."""

from __future__ import annotations

import csv
import sqlite3
from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS

from lfd_study.analysis.export import export_study, guard_cell
from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    Label,
    Participant,
    ParticipantStatus,
    Step,
    Trajectory,
)
from lfd_study.study import repository as repo
from lfd_study.study.kernel.context import get_study
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import simulate_study
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.study.worker import WorkerContext, background_worker


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("=1+1", "'=1+1"),
        ("+cmd", "'+cmd"),
        ("-2", "'-2"),
        ("@SUM(A1)", "'@SUM(A1)"),
        ("\tx", "'\tx"),
        ("plain", "plain"),
        (-0.25, -0.25),
        (3, 3),
        (True, 1),
        (None, ""),
        ({"a": "=x"}, '{"a":"=x"}'),
    ],
)
def test_guard_cell(value: object, expected: object) -> None:
    assert guard_cell(value) == expected


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_pilot_simulation_and_export(
    factory: sessionmaker[Session], policy_dir: Path, tmp_path: Path
) -> None:
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    backend = FeatureRidgeBackend()
    ctx = WorkerContext(factory, backend, policy_dir, lease_s=10)
    runtime = SimRuntime(backend, LocalWeights(factory))
    with background_worker(ctx):
        report = simulate_study(
            factory, protocol, source, n_participants=2, runtime=runtime,
            seed=1, timeout_s=300,
        )  # fmt: skip
    assert report.order_counts == {"hc_block → rc_block": 1, "rc_block → hc_block": 1}
    with unit_of_work(factory) as s:
        participants = s.scalars(select(Participant)).all()
        assert {p.status for p in participants} == {ParticipantStatus.COMPLETED}
        for p in participants:
            policies = {(x.condition, x.n_demos): x for x in repo.participant_policies(s, p.id)}
            assert set(policies) == {("hc", 2), ("hc", 4), ("rc", 2), ("rc", 4)}
            # the shared 2-demo policy is one training, one weights file
            assert policies["hc", 2].weights_sha256 == policies["rc", 2].weights_sha256
            assert policies["hc", 4].dataset_sha256 != policies["rc", 4].dataset_sha256
            for policy in policies.values():
                assert repo.evaluation_count(s, policy.id) == 30
            rc4 = policies["rc", 4]
            kinds = [s.get(Trajectory, t).kind.value for t in rc4.trajectory_ids]  # type: ignore[union-attr]
            assert kinds == ["hc_demo", "hc_demo", "rc_rollout", "rc_rollout"]
        n_steps = s.scalar(select(func.count()).select_from(Step))
        n_labels = s.scalar(select(func.count()).select_from(Label))
        # a name that would be a formula in a spreadsheet
        study = get_study(s, report.study_id)
        study.name = '=HYPERLINK("http://x")'

    out = tmp_path / "export"
    written = export_study(factory, report.study_id, out)
    names = {p.name for p in written}
    assert {
        "steps.csv",
        "labels.csv",
        "results.csv",
        "data_dictionary.csv",
        "study.sqlite3",
    } <= names
    assert not list(out.glob(".*.tmp"))
    results = _read(out / "results.csv")
    from_export = {
        (r["participant_code"], r["condition"], int(r["n_demos"])): float(r["success_rate"])
        for r in results
    }
    from_report = {
        (code, c, n): rate
        for code, by_c in report.success.items()
        for c, by_n in by_c.items()
        for n, rate in by_n.items()
    }
    assert from_export == from_report
    assert len(from_export) == 2 * 4
    # recompute from the raw evaluation rows too: the long tables suffice on their own
    evals = _read(out / "evaluations.csv")
    policies = {r["id"]: r for r in _read(out / "policies.csv")}
    for (code, condition, n), rate in from_export.items():
        rows = [
            int(e["success"]) for e in evals
            if policies[e["policy_id"]]["participant_code"] == code
            and policies[e["policy_id"]]["condition"] == condition
            and int(policies[e["policy_id"]]["n_demos"]) == n
        ]  # fmt: skip
        assert len(rows) == 30
        assert sum(rows) / 30 == rate
    steps = _read(out / "steps.csv")
    assert len(steps) == n_steps
    assert len(_read(out / "labels.csv")) == n_labels
    assert all(r["participant_code"].startswith("P") for r in steps)
    float(steps[0]["control_rotation"])  # numbers stay numbers
    assert any(r["control_rotation"].startswith("-") for r in steps)
    assert _read(out / "studies.csv")[0]["name"].startswith("'=HYPERLINK")
    header = (out / "participants.csv").read_text().splitlines()[0]
    assert "token" not in header
    assert "client_info" not in (out / "participant_sessions.csv").read_text()
    dictionary = _read(out / "data_dictionary.csv")
    assert {(d["table"], d["column"]) for d in dictionary} >= {
        ("steps", "state"),
        ("labels", "revision"),
    }

    copy = sqlite3.connect(out / "study.sqlite3")
    try:
        assert copy.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert copy.execute("SELECT count(*) FROM steps").fetchone() == (n_steps,)
        assert copy.execute("SELECT count(*) FROM policies").fetchone() == (8,)
        tokens = [r[0] for r in copy.execute("SELECT token_sha256 FROM participants")]
        assert all(t.startswith("redacted-") for t in tokens)
    finally:
        copy.close()


def test_driver_processes_report_every_participant_done(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    """With `drivers > 1` progress is polled from the store; the last poll comes after the
    drivers exit, so the last participants to finish are reported done (the CLI's bars
    used to stop a phase short)."""
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    backend = FeatureRidgeBackend()
    ctx = WorkerContext(factory, backend, policy_dir, lease_s=10)
    last: dict[str, str] = {}
    jobs: list[tuple[int, int]] = []
    with background_worker(ctx):
        report = simulate_study(
            factory, protocol, source, n_participants=2, drivers=2, seed=2, timeout_s=300,
            progress=lambda code, _i, phase: last.__setitem__(code, phase),
            jobs_progress=lambda done, total, _running: jobs.append((done, total)),
        )  # fmt: skip
    assert last == {p["code"]: "done" for p in report.participants}
    assert jobs
    assert jobs[-1][0] == jobs[-1][1]
