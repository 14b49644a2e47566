"""The server's cache of loaded policies: every live session's θ stays loaded while the
weights fit, so an episode start does not reload (and re-warm) a policy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lfd_study.study.protocol_settings import Settings
from lfd_study.study.robots import SimRuntime


class _Weights:
    def path(self, sha256: str, legacy: str | None = None) -> Path:
        return Path(sha256)


class _Policy:
    def __init__(self, name: str, nbytes: int) -> None:
        self.name = name
        self.nbytes = nbytes


class _Backend:
    def __init__(self, nbytes: int) -> None:
        self.loads: list[str] = []
        self.nbytes = nbytes

    def policy(self, path: Path, *, preset: str, settings: Settings) -> Any:
        self.loads.append(str(path))
        return _Policy(str(path), self.nbytes)


def _runtime(backend: _Backend, **kw: Any) -> SimRuntime:
    return SimRuntime(backend, _Weights(), **kw)  # type: ignore[arg-type]


def test_ten_sessions_round_robin_load_each_policy_once() -> None:
    backend = _Backend(5 * 2**20)  # a `fast` policy
    runtime = _runtime(backend)
    settings = Settings()
    for _episode in range(3):
        for k in range(10):
            assert runtime.learned(f"sha{k}", "fast", settings).name == f"sha{k}"  # type: ignore[attr-defined]
    assert backend.loads == [f"sha{k}" for k in range(10)]


def test_the_weights_budget_evicts_the_least_recently_used() -> None:
    backend = _Backend(300)
    runtime = _runtime(backend, cache_bytes=1000)
    settings = Settings()
    for k in (0, 1, 2, 0, 3):  # 0 used again before 3 arrives: 1 is the oldest
        runtime.learned(f"sha{k}", "fast", settings)
    runtime.learned("sha1", "fast", settings)
    runtime.learned("sha0", "fast", settings)
    assert backend.loads == ["sha0", "sha1", "sha2", "sha3", "sha1"]
    # One policy larger than the whole budget is still kept while it is the only one.
    big = _Backend(5000)
    alone = _runtime(big, cache_bytes=1000)
    alone.learned("a", "paper", settings)
    alone.learned("a", "paper", settings)
    assert big.loads == ["a"]
