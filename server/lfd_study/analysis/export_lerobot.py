"""A study's demonstrations as a LeRobotDataset v3, so robot-learning code trains on them.

One episode per kept HC demonstration, RC rollout or intervention (HG) rollout (optionally
one condition, one participant), one frame per stored step, at the protocol's control rate:
- ``observation.state`` float32 (`sim.state_vector` order, names in ``meta/info.json``),
- ``observation.image``: the policy's binary view re-rendered from the stored exact state
  (PNG, H×W×1), and with `color` the colour view as ``observation.images.top`` (PNG; no
  video: no encoder is a dependency here, and PNG keeps the frames bit-exact),
- ``action``: the executed command for HC and intervention (HG) rollouts, the
  participant's current label for RC (the executed control where a frame is unlabelled);
  ``label_mask`` marks the supervised frames (all of HC, RC's labelled, HG's human-driven),
- ``action.executed``, ``label_mask``, ``driver_human``, and LeRobot's own ``timestamp``,
  ``frame_index``, ``episode_index``, ``index``, ``task_index``.
Episode metadata (participant code, condition, kind, phase, slot, attempt, success,
initial-state id and set version, trajectory id) rides in ``meta/episodes``; the
statistics in ``meta/stats.json`` are LeRobot's (min, max, mean, std, count, quantiles;
images per channel in [0, 1]). Written with pyarrow from one snapshot of the store, in
the layout ``meta/info.json``, ``meta/stats.json``, ``meta/tasks.parquet``,
``meta/episodes/chunk-000/file-000.parquet``, ``data/chunk-000/file-000.parquet``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.analysis.atomic import atomic_open, atomic_path
from lfd_study.analysis.export_snapshot import PacedFile, store_snapshot
from lfd_study.analysis.loader import latest_labels
from lfd_study.db import models as m
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.render import render_color, render_policy_view
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_vector import state_feature_names, state_vector
from lfd_study.study.errors import InvalidInput, NotFound
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.protocol import CONDITIONS
from lfd_study.study.sim_setup import world_config

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODE_KINDS = (
    m.TrajectoryKind.HC_DEMO,
    m.TrajectoryKind.RC_ROLLOUT,
    m.TrajectoryKind.HG_ROLLOUT,
)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
COLOR_SIZE = 128
IMAGE_STRUCT = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def task_text(config: WorldConfig) -> str:
    """The one task of the dataset, in words."""
    return (
        f"Singulate: push one of the {config.n_objects} objects at least "
        f"{config.success_distance_cm:g} cm clear of all the others."
    )


def features(config: WorldConfig, color: bool) -> dict[str, dict[str, Any]]:
    """``meta/info.json``'s features: dtype, shape and names of every frame column."""
    res = config.policy_resolution
    control = ["rotation", "extension"]
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {
            "dtype": "float32",
            "shape": [len(state_feature_names(config.n_objects))],
            "names": state_feature_names(config.n_objects),
        },
        "observation.image": {
            "dtype": "image",
            "shape": [res, res, 1],
            "names": ["height", "width", "channels"],
        },
    }
    if color:
        feats["observation.images.top"] = {
            "dtype": "image",
            "shape": [COLOR_SIZE, COLOR_SIZE, 3],
            "names": ["height", "width", "channels"],
        }
    feats |= {
        "action": {"dtype": "float32", "shape": [2], "names": control},
        "action.executed": {"dtype": "float32", "shape": [2], "names": control},
        "label_mask": {"dtype": "bool", "shape": [1], "names": None},
        "driver_human": {"dtype": "bool", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    return feats


def _arrow_type(feature: dict[str, Any]) -> pa.DataType:
    if feature["dtype"] == "image":
        return IMAGE_STRUCT
    scalar = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[feature["dtype"]]
    if feature["shape"] == [1]:
        return scalar
    return pa.list_(scalar, feature["shape"][0])


def _hf_feature(feature: dict[str, Any]) -> dict[str, Any]:
    """The Hugging Face `datasets` feature, stored in the Parquet metadata as it does."""
    if feature["dtype"] == "image":
        return {"_type": "Image"}
    value = {"dtype": feature["dtype"], "_type": "Value"}
    if feature["shape"] == [1]:
        return value
    return {"feature": value, "length": feature["shape"][0], "_type": "Sequence"}


def data_schema(feats: dict[str, dict[str, Any]]) -> pa.Schema:
    hf = {"info": {"features": {k: _hf_feature(v) for k, v in feats.items()}}}
    return pa.schema(
        [pa.field(k, _arrow_type(v)) for k, v in feats.items()],
        metadata={"huggingface": json.dumps(hf)},
    )


@dataclass
class _Stats:
    """LeRobot's per-feature statistics, accumulated over frames (images per channel)."""

    values: dict[str, list[npt.NDArray[np.float64]]] = field(default_factory=dict)

    def add(self, key: str, value: npt.NDArray[Any]) -> None:
        self.values.setdefault(key, []).append(np.asarray(value, dtype=np.float64))

    def summary(self, images: Sequence[str]) -> dict[str, dict[str, Any]]:
        def shape(v: npt.NDArray[np.float64]) -> list[Any]:
            return list(v.reshape(-1, 1, 1).tolist())  # LeRobot's image stats are (C, 1, 1)

        out: dict[str, dict[str, Any]] = {}
        for key, chunks in self.values.items():
            if key in images:  # per-frame channel means, mins, maxes, squares (N, 4, C)
                per = np.stack(chunks)
                mean = per[:, 0].mean(axis=0)
                std = np.sqrt(np.maximum(per[:, 3].mean(axis=0) - mean**2, 0.0))

                out[key] = {
                    "min": shape(per[:, 1].min(axis=0)),
                    "max": shape(per[:, 2].max(axis=0)),
                    "mean": shape(mean),
                    "std": shape(std),
                    "count": [len(chunks)],
                }
                continue
            data = np.stack(chunks).reshape(len(chunks), -1)
            entry = {
                "min": data.min(axis=0).tolist(),
                "max": data.max(axis=0).tolist(),
                "mean": data.mean(axis=0).tolist(),
                "std": data.std(axis=0).tolist(),
                "count": [len(chunks)],
            }
            for q in QUANTILES:
                entry[f"q{round(q * 100):02d}"] = np.quantile(data, q, axis=0).tolist()
            out[key] = entry
        return out


def _image_cell(image: npt.NDArray[np.uint8], stats: _Stats, key: str) -> dict[str, Any]:
    ok, png = cv2.imencode(".png", image if image.ndim == 2 else image[:, :, ::-1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    pixels = (image.reshape(-1, 1) if image.ndim == 2 else image.reshape(-1, 3)) / 255.0
    stats.add(
        key,
        np.stack([pixels.mean(0), pixels.min(0), pixels.max(0), (pixels**2).mean(0)]),
    )
    return {"bytes": png.tobytes(), "path": None}


@dataclass(frozen=True)
class Episode:
    """One kept trajectory chosen for the dataset, with its metadata."""

    trajectory_id: int
    participant_code: str
    conditions: tuple[str, ...]
    kind: str
    phase_id: str
    slot: int
    attempt: int
    iteration: int | None
    success: bool | None
    initial_state_id: int


def select_episodes(
    session: Session, study_id: int, condition: str | None, participant: str | None
) -> list[Episode]:
    """The study's kept HC demonstrations and RC rollouts (withdrawn participants left
    out), optionally of one condition and one participant, in trajectory order."""
    rows = session.execute(
        select(m.Trajectory, m.Participant.code)
        .join(m.Participant, m.Participant.id == m.Trajectory.participant_id)
        .where(
            m.Participant.study_id == study_id,
            m.Participant.status != m.ParticipantStatus.WITHDRAWN,
            m.Trajectory.kept.is_(True),
            m.Trajectory.kind.in_(EPISODE_KINDS),
        )
        .order_by(m.Trajectory.id)
    ).all()
    episodes = []
    for traj, code in rows:
        conditions = tuple(str(c) for c in traj.conditions)
        if condition is not None and condition not in conditions:
            continue
        if participant is not None and code != participant:
            continue
        episodes.append(
            Episode(
                trajectory_id=traj.id, participant_code=code, conditions=conditions,
                kind=traj.kind.value, phase_id=traj.phase_id, slot=traj.slot,
                attempt=traj.attempt, iteration=traj.iteration, success=traj.success,
                initial_state_id=traj.initial_state_seed,
            )
        )  # fmt: skip
    return episodes


def _frames(
    session: Session, episode: Episode
) -> Iterator[tuple[SceneState, tuple[float, float], bool]]:
    rows = session.execute(
        select(m.Step.state, m.Step.control_rotation, m.Step.control_extension, m.Step.driver)
        .where(m.Step.trajectory_id == episode.trajectory_id)
        .order_by(m.Step.t)
    ).all()
    for state, rotation, extension, driver in rows:
        yield SceneState.from_json(state), (rotation, extension), driver == m.Driver.HUMAN


def export_lerobot(
    factory: sessionmaker[Session],
    study_id: int,
    out_dir: Path,
    *,
    condition: str | None = None,
    participant: str | None = None,
    color: bool = False,
) -> list[Path]:
    """Write the LeRobot v3 dataset of `study_id` into `out_dir` (emptied of an earlier
    dataset's files first); returns the files written."""
    if condition is not None and condition not in CONDITIONS:
        raise InvalidInput(f"unknown condition {condition!r} (one of {', '.join(CONDITIONS)})")
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("data", "meta"):
        shutil.rmtree(out_dir / stale, ignore_errors=True)
    with store_snapshot(factory) as snapshot:
        session = snapshot.session
        study = session.get(m.Study, study_id)
        if study is None:
            raise NotFound(f"study {study_id} does not exist")
        config = world_config(study_protocol(study).settings)
        episodes = select_episodes(session, study_id, condition, participant)
        if not episodes:
            raise NotFound("no kept demonstrations or rollouts match the filter")
        return _write(session, study, config, episodes, out_dir, color)


def _write(
    session: Session,
    study: m.Study,
    config: WorldConfig,
    episodes: Sequence[Episode],
    out: Path,
    color: bool,
) -> list[Path]:
    feats = features(config, color)
    images = [k for k, v in feats.items() if v["dtype"] == "image"]
    schema = data_schema(feats)
    fps = config.control_hz
    task = task_text(config)
    labels = latest_labels(
        session, [e.trajectory_id for e in episodes if e.kind == m.TrajectoryKind.RC_ROLLOUT]
    )
    totals = _Stats()
    episode_rows: list[dict[str, Any]] = []
    data_path = out / DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True, exist_ok=True)
    index = 0
    with (
        atomic_path(data_path) as tmp,
        open(tmp, "wb") as raw,
        pq.ParquetWriter(PacedFile(raw), schema) as writer,
    ):
        for episode_index, episode in enumerate(episodes):
            stats = _Stats()
            rows: list[dict[str, Any]] = []
            for t, (state, executed, human) in enumerate(_frames(session, episode)):
                label = labels.get((episode.trajectory_id, t))
                is_rc = episode.kind == m.TrajectoryKind.RC_ROLLOUT
                action = label if is_rc and label is not None else executed
                if is_rc:  # the label is the supervision; unlabelled frames have none
                    supervised = label is not None
                elif episode.kind == m.TrajectoryKind.HG_ROLLOUT:  # the take-overs are
                    supervised = human
                else:  # a demonstration: every command is the human's
                    supervised = True
                row: dict[str, Any] = {
                    "observation.state": state_vector(state),
                    "observation.image": _image_cell(
                        render_policy_view(state, config), stats, "observation.image"
                    ),
                    "action": np.asarray(action, dtype=np.float32),
                    "action.executed": np.asarray(executed, dtype=np.float32),
                    "label_mask": supervised,
                    "driver_human": human,
                    "timestamp": np.float32(t / fps),
                    "frame_index": t,
                    "episode_index": episode_index,
                    "index": index + t,
                    "task_index": 0,
                }
                if color:
                    top = render_color(state, config, COLOR_SIZE)
                    row["observation.images.top"] = _image_cell(
                        top, stats, "observation.images.top"
                    )
                for key, value in row.items():
                    if key not in images:
                        stats.add(key, np.asarray(value, dtype=np.float64))
                rows.append(row)
            for key, chunks in stats.values.items():
                for chunk in chunks:
                    totals.add(key, chunk)
            table = pa.Table.from_pylist(
                [{k: _arrow_value(v) for k, v in r.items()} for r in rows], schema=schema
            )
            writer.write_table(table)
            episode_rows.append(
                _episode_row(episode, episode_index, index, len(rows), stats, study, images, task)
            )
            index += len(rows)
    written = [data_path]
    written.append(_write_episodes(out, episode_rows))
    tasks_path = out / "meta" / "tasks.parquet"
    with atomic_path(tasks_path) as tmp:
        _tasks_frame(task).to_parquet(tmp)
    written.append(tasks_path)
    stats_path = out / "meta" / "stats.json"
    with atomic_open(stats_path) as fh:
        json.dump(totals.summary(images), fh, indent=2)
    written.append(stats_path)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "lfd_study_singulation_sim",
        "total_episodes": len(episodes),
        "total_frames": index,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": int(fps) if float(fps).is_integer() else fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": feats,
        "lfd_study": {
            "study_id": study.id,
            "protocol": study.protocol_name,
            "protocol_version": study.protocol_version,
            "protocol_sha256": study.protocol_sha256,
            "state_set_version": study.state_set_version,
            "control_bounds": {
                "rotation_deg": config.bounds.rotation_deg,
                "extension_cm": config.bounds.extension_cm,
            },
        },
    }
    info_path = out / "meta" / "info.json"
    with atomic_open(info_path) as fh:
        json.dump(info, fh, indent=2)
    written.append(info_path)
    return written


def _tasks_frame(task: str) -> Any:
    """``meta/tasks.parquet`` as LeRobot reads it: indexed by the task text."""
    import pandas as pd

    return pd.DataFrame({"task_index": [0]}, index=pd.Index([task], name="task"))


def _arrow_value(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _episode_row(
    episode: Episode,
    episode_index: int,
    start: int,
    length: int,
    stats: _Stats,
    study: m.Study,
    images: Sequence[str],
    task: str,
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "episode_index": episode_index,
        "tasks": [task],
        "length": length,
        "data/chunk_index": 0,
        "data/file_index": 0,
        "dataset_from_index": start,
        "dataset_to_index": start + length,
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
        "trajectory_id": episode.trajectory_id,
        "participant_code": episode.participant_code,
        "condition": "+".join(episode.conditions),
        "kind": episode.kind,
        "phase_id": episode.phase_id,
        "slot": episode.slot,
        "attempt": episode.attempt,
        "iteration": -1 if episode.iteration is None else episode.iteration,
        "success": bool(episode.success),
        "initial_state_id": episode.initial_state_id,
        "state_set_version": study.state_set_version,
    }
    for key, entry in stats.summary(images).items():
        for stat, value in entry.items():
            row[f"stats/{key}/{stat}"] = np.asarray(value, dtype=np.float64).ravel().tolist()
    return row


def _write_episodes(out: Path, rows: list[dict[str, Any]]) -> Path:
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist(rows)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return path
