"""Training workers (`lfd-study worker`) in their own processes beside a command's work.

`serve`/`demo` start one beside the web server and `simulate` several beside its drivers:
torch in a separate process cannot hold the GIL of the event loop or of the synthetic
participants, so live teleoperation keeps its latency while a policy trains.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from lfd_study.cli.parent_watch import PARENT_PID_ENV


@contextlib.contextmanager
def worker_processes(
    db_url: str,
    *,
    backend: str,
    policy_dir: Path,
    count: int = 1,
    quiet: bool = False,
    grace_s: float = 10.0,
) -> Iterator[None]:
    """Run `count` workers for the block; on exit SIGTERM them (each finishes its job
    within `grace_s` or is killed). `quiet` sends their output to /dev/null."""
    command = [
        sys.executable,
        "-m",
        "lfd_study.cli.main",
        "worker",
        "--db",
        db_url,
        "--backend",
        backend,
        "--policy-dir",
        str(policy_dir),
        # A worker dies with its parent, even one killed by SIGKILL (`cli.parent_watch`).
        "--exit-with-parent",
    ]
    output = subprocess.DEVNULL if quiet else None
    env = {**os.environ, "OMP_NUM_THREADS": "1", PARENT_PID_ENV: str(os.getpid())}
    procs = [subprocess.Popen(command, env=env, stdout=output, stderr=output) for _ in range(count)]
    try:
        yield
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
