"""Train in a separate process, so that training never competes with a server's event loop.

`train_in_subprocess` spawns a fresh interpreter (spawn, not fork: torch and fork do not
mix), bounds its torch threads, forwards its per-epoch progress to the caller's callback,
and hands the trained policy back through an atomically written policy file that is
loaded with the preset checked. A failure in the child raises `TrainingFailedError` here.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.policies import CnnPolicy, LinearPolicy, load_policy
from lfd_study.learning.presets import PolicyConfig, get_preset
from lfd_study.learning.training import ProgressCallback, TrainingProgress, train_policy


class TrainingFailedError(RuntimeError):
    """The training process raised, died or timed out."""


def _child(
    dataset: Dataset,
    preset: PolicyConfig,
    seed: int,
    threads: int,
    path: str,
    messages: Any,
) -> None:
    try:
        torch.set_num_threads(threads)
        policy = train_policy(
            dataset,
            preset,
            seed=seed,
            threads=threads,
            device="cpu",
            progress=lambda p: messages.put(("progress", p)),
        )
        policy.save(path)
        messages.put(("done", path))
    except BaseException as error:  # reported to the parent, which raises
        messages.put(("error", f"{type(error).__name__}: {error}"))


def train_in_subprocess(
    dataset: Dataset,
    preset: PolicyConfig | str = "fast",
    *,
    seed: int = 0,
    threads: int = 1,
    progress: ProgressCallback | None = None,
    timeout_s: float | None = None,
) -> CnnPolicy | LinearPolicy:
    """`train_policy` in a child process with `threads` torch threads (CPU)."""
    config = get_preset(preset) if isinstance(preset, str) else preset
    context = mp.get_context("spawn")
    messages = context.Queue()
    with tempfile.TemporaryDirectory(prefix="lfd-train-") as folder:
        path = str(Path(folder) / "policy.pt")
        process = context.Process(
            target=_child, args=(dataset, config, seed, threads, path, messages), daemon=True
        )
        process.start()
        try:
            result = _wait(process, messages, progress, timeout_s)
        finally:
            if process.is_alive():
                process.terminate()
            process.join(5)
        return load_policy(result, expected_config=config)


def _wait(
    process: Any, messages: Any, progress: ProgressCallback | None, timeout_s: float | None
) -> str:
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        if deadline is not None and time.monotonic() > deadline:
            raise TrainingFailedError(f"training did not finish within {timeout_s} s")
        try:
            kind, payload = messages.get(timeout=0.2)
        except queue.Empty:
            if not process.is_alive() and messages.empty():
                code = process.exitcode
                raise TrainingFailedError(f"training process died (exit code {code})") from None
            continue
        if kind == "progress" and progress is not None:
            assert isinstance(payload, TrainingProgress)
            progress(payload)
        elif kind == "done":
            return str(payload)
        elif kind == "error":
            raise TrainingFailedError(str(payload))
