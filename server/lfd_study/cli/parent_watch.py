"""A child process that lives exactly as long as the process that started it.

`lfd-study serve` starts its training worker as a child. The server stops it on a graceful
exit; when the server dies without running any code (SIGKILL, a crash, the OOM killer),
the worker must notice by itself, or each restart adds another orphan polling the database.
Linux sends the child SIGTERM when its parent dies (``PR_SET_PDEATHSIG``), and a watchdog
thread also compares ``getppid()`` with the parent it started under, which covers a parent
that died before the prctl call and other platforms. The parent it compares with is the
one named in ``LFD_PARENT_PID`` (set by the process that starts the worker), not merely the
parent found when the watch starts: a server killed while its worker was still importing
torch has already handed the worker to init by then. The worker then stops taking jobs;
one still running after a grace period is abandoned by exiting, and its lease runs out so
that the next worker takes it again.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import sys
import threading
import time

#: Seconds between checks that the parent is still alive.
PARENT_POLL_S = 0.5
#: The environment variable naming the starting process's pid (`cli.workers` sets it).
PARENT_PID_ENV = "LFD_PARENT_PID"
#: Seconds a job may go on after the parent died before the process exits regardless.
ORPHAN_GRACE_S = 5.0
_PR_SET_PDEATHSIG = 1

log = logging.getLogger("lfd_study.worker")


def _signal_on_parent_death() -> None:
    """Ask Linux for SIGTERM when the parent dies (nothing elsewhere: the watchdog covers it)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def expected_parent() -> int:
    """The pid the worker must outlive: ``LFD_PARENT_PID`` when set, else today's parent."""
    named = os.environ.get(PARENT_PID_ENV, "")
    return int(named) if named.isdigit() else os.getppid()


def exit_with_parent(stop: threading.Event) -> threading.Thread:
    """Set `stop` when the parent is gone; exit if work keeps the process past the grace."""
    parent = expected_parent()
    _signal_on_parent_death()

    def run() -> None:
        while not stop.is_set():
            if os.getppid() != parent:
                log.warning("the server (pid %d) is gone; stopping", parent)
                stop.set()
                break
            time.sleep(PARENT_POLL_S)
        if os.getppid() == parent:
            return  # an ordinary stop: the main thread finishes by itself
        # The process normally ends within the grace, taking this daemon thread with it. If
        # it does not (a job running on, or a non-daemon thread holding the exit after the
        # main thread finished), it ends here.
        time.sleep(ORPHAN_GRACE_S)
        log.warning("a job outlived the server by %.0f s; exiting", ORPHAN_GRACE_S)
        os._exit(3)

    thread = threading.Thread(target=run, name="lfd-parent-watch", daemon=True)
    thread.start()
    return thread
