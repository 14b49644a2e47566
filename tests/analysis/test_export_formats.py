"""One simulated pilot study (built once for the module) exported every way and read back
by other readers: LeRobot v3 through pyarrow and pandas, the Parquet tables and the CSVs
through pandas with the dtypes the data dictionary states, and every stored trajectory
replayed through the simulator."""

from __future__ import annotations

import csv
import json
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import PROTOCOLS
from typer.testing import CliRunner

from lfd_study.analysis import data_dictionary as dd
from lfd_study.analysis.export import export_study
from lfd_study.analysis.export_lerobot import export_lerobot
from lfd_study.analysis.export_parquet import read_parquet_frame
from lfd_study.analysis.loader import latest_labels
from lfd_study.analysis.replay_check import check_replay
from lfd_study.cli.main import app
from lfd_study.db import make_engine, make_session_factory
from lfd_study.db import models as m
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.render import render_policy_view
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_vector import state_vector
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import simulate_study
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.study.worker import WorkerContext, background_worker


@dataclass(frozen=True)
class Pilot:
    url: str
    factory: sessionmaker[Session]
    study_id: int
    out: Path


@pytest.fixture(scope="module")
def pilot(sqlite_template: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pilot]:
    root = tmp_path_factory.mktemp("pilot")
    path = root / "store.sqlite3"
    with sqlite3.connect(sqlite_template) as src, sqlite3.connect(path) as dst:
        src.backup(dst)
    engine = make_engine(f"sqlite:///{path}")
    factory = make_session_factory(engine)
    protocol, source = load_protocol(PROTOCOLS / "pilot.yaml")
    backend = FeatureRidgeBackend()
    (root / "policies").mkdir()
    runtime = SimRuntime(backend, LocalWeights(factory))
    with background_worker(WorkerContext(factory, backend, root / "policies", lease_s=10)):
        report = simulate_study(
            factory, protocol, source, n_participants=2, runtime=runtime,
            seed=3, timeout_s=300,
        )  # fmt: skip
    yield Pilot(f"sqlite:///{path}", factory, report.study_id, root)
    engine.dispose()


def _kept(session: Session, study_id: int) -> list[m.Trajectory]:
    return list(
        session.scalars(
            select(m.Trajectory)
            .join(m.Participant, m.Participant.id == m.Trajectory.participant_id)
            .where(
                m.Participant.study_id == study_id,
                m.Trajectory.kept.is_(True),
                m.Trajectory.kind.in_([m.TrajectoryKind.HC_DEMO, m.TrajectoryKind.RC_ROLLOUT]),
            )
            .order_by(m.Trajectory.id)
        )
    )


def test_lerobot_v3_dataset_reads_back_as_the_store(pilot: Pilot) -> None:
    out = pilot.out / "lerobot"
    export_lerobot(pilot.factory, pilot.study_id, out)
    info = json.loads((out / "meta/info.json").read_text())
    frames = pq.read_table(out / "data/chunk-000/file-000.parquet")
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pd.read_parquet(out / "meta/tasks.parquet")
    stats = json.loads((out / "meta/stats.json").read_text())
    config = WorldConfig()
    with pilot.factory() as session:
        kept = _kept(session, pilot.study_id)
        steps = {
            t.id: session.scalars(
                select(m.Step).where(m.Step.trajectory_id == t.id).order_by(m.Step.t)
            ).all()
            for t in kept
        }
        labels = latest_labels(session, [t.id for t in kept])
    # one episode per kept trajectory, one frame per stored step
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == len(episodes) == len(kept) > 0
    assert info["total_frames"] == frames.num_rows == sum(len(s) for s in steps.values())
    assert info["fps"] == 10
    assert {t.kind for t in kept} == {m.TrajectoryKind.HC_DEMO, m.TrajectoryKind.RC_ROLLOUT}
    # the features match the file: every column, dtype and shape
    assert set(frames.column_names) == set(info["features"])
    rows = frames.to_pylist()
    for name, feature in info["features"].items():
        value = rows[0][name]
        if feature["dtype"] == "image":
            image = cv2.imdecode(np.frombuffer(value["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
            assert image.reshape(*image.shape[:2], -1).shape == tuple(feature["shape"])
        elif feature["shape"] != [1]:
            assert len(value) == feature["shape"][0], name
    assert len(info["features"]["observation.state"]["names"]) == 4 + 3 * config.n_objects
    assert not dd.undocumented("lerobot_episodes", list(episodes[0]))
    assert not dd.undocumented("lerobot_frames", frames.column_names)
    assert list(tasks["task_index"]) == [0]
    assert "Singulate" in tasks.index[0]
    index = 0
    for e, (episode, traj) in enumerate(zip(episodes, kept, strict=True)):
        assert episode["trajectory_id"] == traj.id
        assert episode["dataset_from_index"] == index
        assert episode["length"] == len(steps[traj.id])
        assert episode["kind"] == traj.kind.value
        assert episode["participant_code"].startswith("P")
        for step in steps[traj.id]:
            row = rows[index]
            assert (row["episode_index"], row["frame_index"], row["index"]) == (e, step.t, index)
            state = SceneState.from_json(step.state)
            executed = [step.control_rotation, step.control_extension]
            np.testing.assert_array_equal(row["action.executed"], np.float32(executed))
            if traj.kind == m.TrajectoryKind.HC_DEMO:
                expected = executed
            else:
                expected = list(labels.get((traj.id, step.t), executed))
                assert row["label_mask"] == ((traj.id, step.t) in labels)
            np.testing.assert_array_equal(row["action"], np.float32(expected))
            np.testing.assert_array_equal(row["observation.state"], state_vector(state))
            png = np.frombuffer(row["observation.image"]["bytes"], np.uint8)
            image = cv2.imdecode(png, cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(image, render_policy_view(state, config))
            index += 1
        assert episode["dataset_to_index"] == index
    states = np.array([r["observation.state"] for r in rows], dtype=np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], states.mean(0), rtol=1e-6)
    assert stats["observation.image"]["mean"][0][0][0] == pytest.approx(
        np.mean(
            [
                render_policy_view(SceneState.from_json(s.state), config).mean() / 255
                for ss in steps.values()
                for s in ss
            ]
        )
    )
    # filtered by condition: only the trajectories that feed it
    hc = pilot.out / "lerobot_hc"
    export_lerobot(pilot.factory, pilot.study_id, hc, condition="hc")
    hc_episodes = pq.read_table(hc / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert {e["trajectory_id"] for e in hc_episodes} == {t.id for t in kept if "hc" in t.conditions}


def _dictionary(out: Path) -> dict[str, dict[str, dict[str, str]]]:
    by_table: dict[str, dict[str, dict[str, str]]] = {}
    with (out / "data_dictionary.csv").open(newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            by_table.setdefault(row["table"], {})[row["column"]] = row
    return by_table


def test_parquet_tables_round_trip_with_the_dictionarys_dtypes(pilot: Pilot) -> None:
    out = pilot.out / "parquet"
    export_study(
        pilot.factory, pilot.study_id, out, fmt="parquet", sqlite_copy=False,
        opt_in=["interaction_events"],
    )  # fmt: skip
    dictionary = _dictionary(out)
    assert "interaction_events" in dictionary
    assert all(d["description"] for t in dictionary.values() for d in t.values())
    for table, columns in dictionary.items():
        frame = read_parquet_frame(out / f"{table}.parquet")
        assert list(frame.columns) == list(columns), table
        for name, doc in columns.items():
            assert str(frame[name].dtype) == doc["pandas_dtype"], (table, name)
    trajectories = read_parquet_frame(out / "trajectories.parquet")
    assert trajectories["iteration"].isna().any()
    assert trajectories["iteration"].notna().any()
    assert str(trajectories["started_at"].dt.tz) == "UTC"
    studies = read_parquet_frame(out / "studies.parquet")
    with pilot.factory() as session:
        study = session.get(m.Study, pilot.study_id)
        assert study is not None
        assert studies["protocol_version"][0] == study.protocol_version
        n_steps = len(session.scalars(select(m.Step.id)).all())
    steps = read_parquet_frame(out / "steps.parquet")
    assert len(steps) == n_steps
    first = SceneState.from_json(steps["state"][0])
    assert steps["object_2_angle"][0] == first.objects[2].angle
    assert steps["gripper_y"][0] == first.robot.gripper_position[1]


def test_csvs_load_with_the_dictionarys_dtypes_and_describe_themselves(pilot: Pilot) -> None:
    out = pilot.out / "csv"
    export_study(pilot.factory, pilot.study_id, out)
    dictionary = _dictionary(out)
    for table, columns in dictionary.items():
        dtypes = {n: d["pandas_dtype"] for n, d in columns.items() if d["type"] != "datetime"}
        stamps = [n for n, d in columns.items() if d["type"] == "datetime"]
        frame = pd.read_csv(out / f"{table}.csv", dtype=dtypes)
        for name, dtype in dtypes.items():
            assert str(frame[name].dtype) == dtype, (table, name)
        for name in stamps:
            parsed = pd.to_datetime(frame[name], utc=True, format="ISO8601")
            assert parsed.notna().sum() == frame[name].notna().sum(), (table, name)
        text = (out / f"{table}.csv").read_text(encoding="utf-8")
        header = text.splitlines()[0].split(",")
        assert header == list(columns)
        for name, doc in columns.items():
            if doc["type"] == "integer":
                cells = [r[name] for r in csv.DictReader(text.splitlines())]
                assert not any(c.endswith(".0") for c in cells), (table, name)
            if doc["type"] == "datetime":
                cells = [r[name] for r in csv.DictReader(text.splitlines()) if r[name]]
                assert all(c.endswith("+00:00") for c in cells), (table, name)
    assert not (out / "interaction_events.csv").exists()  # only when asked for
    participants = pd.read_csv(out / "participants.csv")
    assert "code" not in participants.columns
    assert "participant_code" in participants.columns
    studies = pd.read_csv(out / "studies.csv", dtype={"protocol_version": "string"})
    assert isinstance(studies["protocol_version"][0], str)
    package = json.loads((out / "datapackage.json").read_text())
    resources = {r["path"]: r for r in package["resources"]}
    assert {"steps.csv", "results.csv", "data_dictionary.csv", "study.sqlite3"} <= set(resources)
    for table, columns in dictionary.items():
        fields = resources[f"{table}.csv"]["schema"]["fields"]
        assert [f["name"] for f in fields] == list(columns)
        assert all(f["description"] for f in fields)
    copy = sqlite3.connect(out / "study.sqlite3")
    try:
        stamp = copy.execute("SELECT started_at FROM trajectories LIMIT 1").fetchone()[0]
        assert stamp.endswith("+00:00")
        columns = [r[1] for r in copy.execute("PRAGMA table_info(participant_sessions)")]
        assert "client_info" not in columns
    finally:
        copy.close()


def test_every_stored_trajectory_replays_exactly(pilot: Pilot) -> None:
    with pilot.factory() as session:
        ids = session.scalars(select(m.Trajectory.id).order_by(m.Trajectory.id)).all()
        results = [check_replay(session, tid) for tid in ids]
    assert results
    assert all(r.exact for r in results), [r for r in results if not r.exact]
    with_steps = [r for r in results if r.steps]
    assert all(r.replayed_success == r.stored_success for r in with_steps if r.stored_success)
    done = CliRunner().invoke(app, ["replay", "--trajectory", str(ids[0]), "--db", pilot.url])
    assert done.exit_code == 0, done.output
    assert "reproduced exactly" in done.output


def test_replay_reports_a_tampered_state(pilot: Pilot, tmp_path: Path) -> None:
    copy = tmp_path / "tampered.sqlite3"
    with sqlite3.connect(pilot.url.removeprefix("sqlite:///")) as src, sqlite3.connect(copy) as dst:
        src.backup(dst)
    conn = sqlite3.connect(copy)
    tid, t, state = conn.execute(
        "SELECT trajectory_id, t, state FROM steps WHERE t = 5 ORDER BY id LIMIT 1"
    ).fetchone()
    data = json.loads(state)
    data["objects"][0]["position"][0] += 1e-9
    conn.execute(
        "UPDATE steps SET state = ? WHERE trajectory_id = ? AND t = ?",
        (json.dumps(data), tid, t),
    )
    conn.commit()
    conn.close()
    done = CliRunner().invoke(
        app, ["replay", "--trajectory", str(tid), "--db", f"sqlite:///{copy}"]
    )
    assert done.exit_code == 1
    assert "the first at step 5" in done.output
