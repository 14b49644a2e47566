"""`lfd-study serve` never leaves its training worker or its pile helper behind: not on
SIGTERM (systemd, `docker stop`), not on SIGINT, not when the server is killed outright."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from api.live import free_port
from processes import alive, wait_gone


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def _role(pid: int) -> str:
    """Which of the server's two children this is: the training worker or the pile helper."""
    argv = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
    if "worker" in argv:
        return "worker"
    return "pile helper" if "lfd_study.sim.pile_draws" in argv else " ".join(argv)


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
@pytest.mark.parametrize(
    "how", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=lambda s: s.name
)
def test_no_worker_outlives_the_server(tmp_path: Path, how: signal.Signals) -> None:
    port = free_port()
    env = {
        **os.environ,
        "LFD_DATABASE_URL": f"sqlite:///{tmp_path / 'serve.sqlite3'}",
        "LFD_POLICY_DIR": str(tmp_path / "policies"),
        "LFD_LEARNING_BACKEND": "feature_ridge",
        "LFD_LOG_LEVEL": "warning",
    }
    serve = subprocess.Popen(
        [sys.executable, "-m", "lfd_study.cli.main", "serve", "--port", str(port)],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    children: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 120
        while True:
            assert serve.poll() is None, serve.stderr.read().decode() if serve.stderr else ""
            assert time.monotonic() < deadline, "the server did not come up"
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/participant/ping").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        children = {_role(pid): pid for pid in _children(serve.pid)}
        assert sorted(children) == ["pile helper", "worker"], children
        # Give the worker time to reach its polling loop (and set up its parent watch).
        time.sleep(3)
        os.kill(serve.pid, how)
        serve.wait(timeout=30)
        for role, pid in children.items():
            assert wait_gone(pid, timeout=15), f"{role} {pid} outlived the server ({how.name})"
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()
        if serve.stderr is not None:
            serve.stderr.close()
        for pid in children.values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_worker_whose_server_died_before_its_watch_started_stops() -> None:
    """The server was SIGKILLed while its worker was still starting (importing torch takes
    seconds): by the time the watch starts, the worker's parent is already init, so the
    watch compares with the pid the server named (``LFD_PARENT_PID``), not today's parent."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    code = (
        "import threading\n"
        "from lfd_study.cli.parent_watch import exit_with_parent\n"
        "stop = threading.Event()\n"
        "exit_with_parent(stop)\n"
        "print('stopped' if stop.wait(10) else 'still running')\n"
    )
    env = {**os.environ, "LFD_PARENT_PID": str(gone.pid)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.stdout.strip() == "stopped", out.stderr
