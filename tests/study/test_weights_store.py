"""Policy weights travel through the database by content hash: a host with its own disk
fetches, checks and caches them; a killed writer's temporary files go at worker start."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import PolicyWeights
from lfd_study.study.training.weights import (
    DEFAULT_STORE,
    LocalWeights,
    WeightsMissingError,
    remove_temp_files,
    sha256_of,
)


def test_another_host_fetches_checks_and_caches_the_weights(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    trainer = LocalWeights(factory, tmp_path / "worker-disk")
    _, data, sha = trainer.save(lambda p: p.write_bytes(b"weights" * 1000))
    with unit_of_work(factory) as s:
        assert DEFAULT_STORE.put(s, data) == sha == sha256_of(data)
        assert DEFAULT_STORE.put(s, data) == sha  # idempotent: one row per content
    with unit_of_work(factory) as s:
        assert s.query(PolicyWeights).count() == 1

    web = LocalWeights(factory, tmp_path / "web-disk")
    path = web.path(sha)
    assert path.parent == (tmp_path / "web-disk").resolve()
    assert path.read_bytes() == data
    with unit_of_work(factory) as s:  # once cached, the store is not asked again
        s.delete(s.get(PolicyWeights, sha))
    assert web.path(sha) == path
    with pytest.raises(WeightsMissingError):
        LocalWeights(factory, tmp_path / "third-disk").path(sha)


def test_corrupt_stored_weights_are_refused(factory: sessionmaker[Session], tmp_path: Path) -> None:
    with unit_of_work(factory) as s:
        sha = DEFAULT_STORE.put(s, b"good bytes")
        row = s.get(PolicyWeights, sha)
        assert row is not None
        row.data = b"flipped bits"
    cache = tmp_path / "cache"
    with pytest.raises(WeightsMissingError, match="do not match"):
        LocalWeights(factory, cache).path(sha)
    assert not cache.exists() or not list(cache.iterdir())


def test_a_pre_0400_row_falls_back_to_its_file_when_it_is_here(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    legacy = tmp_path / "old.policy"
    legacy.write_bytes(b"old weights")
    assert LocalWeights(factory, tmp_path / "c").path("0" * 64, str(legacy)) == legacy


def test_worker_start_removes_stale_temporary_files(tmp_path: Path) -> None:
    stale, fresh, kept = tmp_path / ".tmp-a.policy", tmp_path / ".tmp-b.policy", tmp_path / "x"
    for path in (stale, fresh, kept):
        path.write_bytes(b"partial")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    os.utime(kept, (old, old))
    assert remove_temp_files(tmp_path) == 1
    assert not stale.exists()
    assert fresh.exists()  # may be another live worker's write in progress
    assert kept.exists()
