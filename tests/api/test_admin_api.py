"""What the dashboard's API does: studies, enrolment, progress, replays, evaluations,
withdrawal, analysis and exports — each write audited, no expected error a 500."""

from __future__ import annotations

import io
import json
import sqlite3
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.test_admin_security import PASSWORD, AdminEnv, admin_env, fast_hasher, login
from lfd_study.api.settings import ApiSettings
from lfd_study.db import unit_of_work
from lfd_study.db.models import AuditEvent, Job, JobKind, JobStatus, Policy
from lfd_study.study.kernel.context import get_study
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import Simulation, SyntheticParticipant
from lfd_study.study.training.registry import load_backend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors.participants import ParticipantParams

__all__ = ["admin_env", "fast_hasher"]  # fixtures shared with the security tests


@pytest.fixture
def client(admin_env: AdminEnv) -> Iterator[TestClient]:
    with TestClient(admin_env.app) as c:
        c.headers["X-CSRF-Token"] = login(c)
        yield c


def _actions(env: AdminEnv) -> list[str]:
    with env.factory() as s:
        return [a for (a,) in s.query(AuditEvent.action).order_by(AuditEvent.id)]


def _drive(env: AdminEnv, tasks: int) -> None:
    """The enrolled participant does `tasks` tasks through the engine (synthetic)."""
    with env.factory() as s:
        settings = study_protocol(get_study(s, env.study_id)).settings
    sim = Simulation(
        env.factory, SimRuntime(load_backend("feature_ridge"), LocalWeights(env.factory)), settings
    )
    rng = np.random.default_rng(0)
    p = SyntheticParticipant(env.participant_id, "P001", [], ParticipantParams().draw(rng), rng)
    for _ in range(tasks):
        sim.step(p)


def test_create_study_from_the_library_and_list_it(client: TestClient, admin_env: AdminEnv) -> None:
    protocols = client.get("/api/admin/protocols").json()
    assert {p["name"] for p in protocols} >= {"laskey2017_singulation.yaml", "pilot.yaml"}
    r = client.post(
        "/api/admin/studies",
        json={"library_file": "laskey2017_singulation.yaml", "name": "main study"},
    )
    assert r.status_code == 200, r.text
    study = r.json()
    assert study["name"] == "main study"
    assert study["blocks"] == ["hc_block", "rc_block"]
    assert study["id"] in {s["id"] for s in client.get("/api/admin/studies").json()}
    assert "study.create" in _actions(admin_env)


@pytest.mark.parametrize(
    "body",
    [
        {"library_file": "../pyproject.toml"},
        {"library_file": "/etc/passwd"},
        {"library_file": "missing.yaml"},
    ],
)
def test_no_user_chosen_paths(client: TestClient, body: dict[str, str]) -> None:
    assert client.post("/api/admin/studies", json=body).status_code == 404


def test_invalid_upload_names_file_field_and_problem(client: TestClient) -> None:
    text = (
        "name: x\nversion: '1'\ntitle: t\nsettings: {horizon: 0}\nphases: [{kind: nope, id: a}]\n"
    )
    r = client.post(
        "/api/admin/studies", json={"upload_name": "../x/mine.yaml", "upload_text": text}
    )
    assert r.status_code == 422
    body = r.json()
    assert body["error"] == "ProtocolError"
    fields = {p["field"] for p in body["problems"]}
    assert "settings.horizon" in fields
    assert any(f and f.startswith("phases[0]") for f in fields)
    assert {p["file"] for p in body["problems"]} == {"mine.yaml"}
    r = client.post("/api/admin/studies", json={"upload_name": "y.yaml", "upload_text": "a: [b"})
    assert r.status_code == 422
    assert "YAML" in r.json()["problems"][0]["problem"]


@pytest.mark.parametrize(
    "body",
    [{}, {"library_file": "pilot.yaml", "upload_text": "x"}, {"library_file": 3}, {"bogus": 1}],
)
def test_bad_create_bodies_are_422(client: TestClient, body: dict[str, object]) -> None:
    assert client.post("/api/admin/studies", json=body).status_code == 422


def test_enrol_gives_working_links_and_qr_codes(client: TestClient, admin_env: AdminEnv) -> None:
    r = client.post(f"/api/admin/studies/{admin_env.study_id}/participants", json={"n": 2})
    assert r.status_code == 200, r.text
    enrolled = r.json()["enrolled"]
    assert [e["code"] for e in enrolled] == ["P002", "P003"]
    assert all(e["qr_svg"].startswith("<svg") for e in enrolled)
    link = enrolled[0]["link"]
    assert link.startswith(ApiSettings().participant_base_url() + "/p/"), link
    with TestClient(admin_env.app) as participant:
        path = "/p/" + link.split("/p/", 1)[1]
        assert participant.get(path, follow_redirects=False).status_code == 303
    detail = client.get(f"/api/admin/studies/{admin_env.study_id}").json()
    rows = detail["counterbalance"]["rows"]
    assert [r["code"] for r in rows] == ["P001", "P002", "P003"]
    assert sum(detail["counterbalance"]["order_counts"].values()) == 3
    for n in (0, 201, -1):
        r = client.post(f"/api/admin/studies/{admin_env.study_id}/participants", json={"n": n})
        assert r.status_code == 422
    assert client.post("/api/admin/studies/999/participants", json={"n": 1}).status_code == 404


def test_progress_replay_and_live_view(client: TestClient, admin_env: AdminEnv) -> None:
    _drive(admin_env, 8)
    prog = client.get(f"/api/admin/studies/{admin_env.study_id}/progress").json()
    (p,) = prog["participants"]
    assert p["phase_index"] > 2
    assert p["last_activity_at"] is not None
    assert p["connection"] == "offline"
    detail = client.get(f"/api/admin/participants/{admin_env.participant_id}").json()
    with_steps = [t for t in detail["trajectories"] if t["steps"] > 0]
    assert with_steps
    traj = with_steps[-1]
    replay = client.get(f"/api/admin/trajectories/{traj['id']}/replay").json()
    assert len(replay["frames"]) == traj["steps"]
    assert replay["scene"]["bodies"]
    assert [f["t"] for f in replay["frames"]] == list(range(traj["steps"]))
    live = client.get(f"/api/admin/participants/{admin_env.participant_id}/live").json()
    assert live["trajectory_id"] is not None
    assert live["scene"] is not None
    again = client.get(
        f"/api/admin/participants/{admin_env.participant_id}/live",
        params={"trajectory_id": live["trajectory_id"], "after_t": live["next_t"]},
    ).json()
    assert again["scene"] is None
    assert again["frames"] == []
    assert client.get("/api/admin/trajectories/99999/replay").status_code == 404
    assert client.get("/api/admin/participants/99999/live").status_code == 404


def test_pause_resume_withdraw_are_audited_and_withdrawn_excluded(
    client: TestClient, admin_env: AdminEnv
) -> None:
    pid = admin_env.participant_id
    url = f"/api/admin/participants/{pid}/status"
    assert client.post(url, json={"status": "paused", "reason": "break"}).status_code == 200
    assert client.get(f"/api/admin/participants/{pid}").json()["progress"]["status"] == "paused"
    assert client.post(url, json={"status": "active", "reason": "back"}).status_code == 200
    assert client.post(url, json={"status": "completed", "reason": "x"}).status_code == 422
    assert client.post(url, json={"status": "paused", "reason": ""}).status_code == 422
    assert client.post(url, json={"status": "withdrawn", "reason": "asked"}).status_code == 200
    assert client.post(url, json={"status": "active", "reason": "oops"}).status_code == 409
    analysis = client.get(f"/api/admin/studies/{admin_env.study_id}/analysis").json()
    assert analysis["result"]["excluded"] == ["P001"]
    assert "P001" not in analysis["result"]["participants"]
    with admin_env.factory() as s:
        events = s.query(AuditEvent).filter_by(action="participant.status").all()
        assert [e.details["status"] for e in events] == ["paused", "active", "withdrawn"]
        assert {e.actor for e in events} == {"admin:alice"}


def test_analysis_figures_are_svg_from_a_fixed_list(
    client: TestClient, admin_env: AdminEnv
) -> None:
    data = client.get(f"/api/admin/studies/{admin_env.study_id}/analysis").json()
    assert "fig5_success_vs_demos" in data["figures"]
    for name in data["figures"]:
        r = client.get(f"/api/admin/studies/{admin_env.study_id}/analysis/figures/{name}.svg")
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("image/svg+xml")
    base = f"/api/admin/studies/{admin_env.study_id}/analysis/figures"
    assert client.get(f"{base}/nope.svg").status_code == 404
    assert client.get(f"{base}/..%2Fetc.svg").status_code in (404, 422)


def _seed_policy(env: AdminEnv, tmp: Path) -> int:
    weights = tmp / "weights.policy"
    weights.write_bytes(b"fake weights")
    with unit_of_work(env.factory) as s:
        policy = Policy(
            participant_id=env.participant_id,
            condition="hc",
            iteration=0,
            n_demos=2,
            dataset_sha256="d" * 64,
            trajectory_ids=[],
            preset="fast",
            weights_path=str(weights),
            weights_sha256="w" * 64,
            training_metrics={"loss": 0.1},
            code_version="test",
        )
        s.add(policy)
        s.flush()
        return policy.id


def test_rerun_evaluation_enqueues_the_store_job(
    client: TestClient, admin_env: AdminEnv, tmp_path: Path
) -> None:
    policy_id = _seed_policy(admin_env, tmp_path)
    r = client.post(f"/api/admin/policies/{policy_id}/evaluate")
    assert r.status_code == 200, r.text
    job_id = r.json()["job"]["id"]
    assert r.json()["queued"] is True
    with unit_of_work(admin_env.factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.kind == JobKind.EVALUATE_POLICY
        job.status = JobStatus.FAILED
        job.error = "boom"
    r = client.post(f"/api/admin/policies/{policy_id}/evaluate")
    assert r.json() == {**r.json(), "queued": True}
    assert r.json()["job"]["status"] == "queued"
    assert r.json()["job"]["id"] == job_id
    assert _actions(admin_env).count("policy.evaluate") == 2
    assert client.post("/api/admin/policies/9999/evaluate").status_code == 404
    detail = client.get(f"/api/admin/participants/{admin_env.participant_id}").json()
    (pol,) = detail["policies"]
    assert pol["evaluation_jobs"][0]["id"] == job_id


def test_policy_download_has_weights_and_metadata(
    client: TestClient, admin_env: AdminEnv, tmp_path: Path
) -> None:
    policy_id = _seed_policy(admin_env, tmp_path)
    r = client.get(f"/api/admin/policies/{policy_id}/download")
    assert r.status_code == 200
    assert "attachment" in r.headers["content-disposition"]
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        assert zf.read("weights.policy") == b"fake weights"
        meta = json.loads(zf.read("metadata.json"))
    assert meta["participant"] == "P001"
    assert meta["condition"] == "hc"
    assert "export.policy" in _actions(admin_env)


def test_exports_are_streamed_audited_and_hold_no_secrets(
    client: TestClient, admin_env: AdminEnv, tmp_path: Path
) -> None:
    _drive(admin_env, 4)
    sid = admin_env.study_id
    r = client.get(f"/api/admin/studies/{sid}/exports/csv.zip")
    assert r.status_code == 200, r.text
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        names = {Path(n).name for n in zf.namelist()}
        blob = b"".join(zf.read(n) for n in zf.namelist())
    assert {"data_dictionary.csv", "participants.csv", "steps.csv"} <= names
    assert b"argon2" not in blob
    r = client.get(f"/api/admin/studies/{sid}/exports/sqlite")
    assert r.status_code == 200
    copy = tmp_path / "copy.sqlite3"
    copy.write_bytes(r.content)
    with sqlite3.connect(copy) as conn:
        tables = {t for (t,) in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    conn.close()
    assert "participants" in tables
    assert not tables & {"experimenter_accounts", "admin_sessions", "admin_login_attempts"}
    r = client.get(f"/api/admin/studies/{sid}/exports/dump.sql")
    assert r.status_code == 200
    assert r.text.startswith("BEGIN TRANSACTION;")
    assert "experimenter_accounts" not in r.text
    assert PASSWORD not in r.text
    actions = _actions(admin_env)
    assert {"export.csv", "export.sqlite", "export.sql_dump"} <= set(actions)
    assert client.get("/api/admin/studies/999/exports/csv.zip").status_code == 404


def test_audit_log_pages_newest_first(client: TestClient, admin_env: AdminEnv) -> None:
    for _ in range(3):
        client.post(f"/api/admin/studies/{admin_env.study_id}/participants", json={"n": 1})
    page = client.get(f"/api/admin/studies/{admin_env.study_id}/audit", params={"limit": 2})
    events = page.json()["events"]
    assert len(events) == 2
    assert events[0]["id"] > events[1]["id"]
    older = client.get(
        f"/api/admin/studies/{admin_env.study_id}/audit",
        params={"limit": 2, "before_id": page.json()["next_before_id"]},
    ).json()["events"]
    assert older[0]["id"] < events[1]["id"]
    everything = client.get("/api/admin/audit").json()["events"]
    assert any(e["action"] == "admin.login" for e in everything)


def test_withdrawn_data_is_deleted_only_when_asked(client: TestClient, admin_env: AdminEnv) -> None:
    from lfd_study.db.models import Participant, Step, Trajectory

    _drive(admin_env, 6)
    pid = admin_env.participant_id
    url = f"/api/admin/participants/{pid}/delete-data"
    body = {"confirm_code": "P001", "reason": "participant asked"}
    assert client.post(url, json=body).status_code == 409  # not withdrawn yet
    status = f"/api/admin/participants/{pid}/status"
    assert client.post(status, json={"status": "withdrawn", "reason": "asked"}).status_code == 200
    with admin_env.factory() as s:
        assert s.query(Trajectory).filter_by(participant_id=pid).count() > 0  # kept on withdrawal
    wrong = client.post(url, json={**body, "confirm_code": "P002"})
    assert wrong.status_code == 422
    r = client.post(url, json=body)
    assert r.status_code == 200, r.text
    assert r.json()["deleted"]["steps"] > 0
    with admin_env.factory() as s:
        assert s.query(Trajectory).filter_by(participant_id=pid).count() == 0
        assert s.query(Step).count() == 0
        participant = s.get(Participant, pid)
        assert participant is not None
        assert participant.status.value == "withdrawn"
    assert "participant.delete_data" in _actions(admin_env)
    detail = client.get(f"/api/admin/participants/{pid}").json()
    assert detail["trajectories"] == []
