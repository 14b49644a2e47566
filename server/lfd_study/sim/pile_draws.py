"""Drawing a slot's first reachable pile, in this process or in a helper process.

A training-stream pile costs 8-18 ms of pure-Python rejection sampling (v5: 3.2 pile
draws per state, each a few hundred separating-axis tests), plus a redraw whenever the
gripper cannot reach it in time. In the web server that CPU holds the GIL: at 40 live
sessions the page previews' draws were ~23 % of the web process's GIL time, and the event
loop (every step) and the database thread (every start and commit) waited behind them
(issue 14). A web server therefore hands its draws to one helper process
(`use_helper_process`), which runs the same code on another core; everything else (the
CLI, the analysis, the tests) draws in-process, and a server whose helper cannot start,
dies twice or hangs draws in-process too, rather than refuse or strand a participant.

The helper runs this module's own functions on the same build, so its piles are the
in-process piles bit for bit (`tests/sim/test_pile_draws.py`). It speaks pickles over its
stdin and stdout (one request, one reply; both ends are this build, nothing else writes to
the pipe), runs at a lower CPU priority than the server, and exits when the server closes
the pipe, also when the server is killed.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import pickle
import select
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import IO, Any

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_state
from lfd_study.sim.reach import pile_gap_cm
from lfd_study.sim.state import SceneState

log = logging.getLogger(__name__)

#: How much nicer than the web server the helper runs (steps first, previews after).
HELPER_NICENESS = 5
#: The longest a draw may take in the helper before it counts as hung. A v5 slot's draw
#: is 8-18 ms, and 50 redraws (`streams.MAX_DRAWS`) take about a second on this machine.
REPLY_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class ReachableDraw:
    """A slot's pile: the first of its redraws the gripper can reach, or none of them."""

    #: The pile's `SceneState` JSON; None when no draw was reachable.
    state_json: str | None
    #: Its index in the stream (index + k * stride for the k-th redraw).
    drawn: int
    #: The smallest gap (cm) of the draws that were out of reach; 0 when one was reached.
    nearest_gap_cm: float


def first_reachable(
    config: WorldConfig, stream: int, index: int, *, draws: int, stride: int
) -> ReachableDraw:
    """Member `index` of training stream `stream`, or its first redraw (index + k·stride)
    that some object of which the gripper can touch within the protocol's horizon."""
    best = float("inf")
    for k in range(draws):
        drawn = index + k * stride
        state = training_state(config, stream, drawn).to_json()
        gap = pile_gap_cm(config, SceneState.from_json(state), config.horizon)
        if gap == 0.0:
            return ReachableDraw(state, drawn, 0.0)
        best = min(best, gap)
    return ReachableDraw(None, index + (draws - 1) * stride, best)


@dataclass(frozen=True)
class _Request:
    config: WorldConfig
    stream: int
    index: int
    draws: int
    stride: int


class HelperProcess:
    """One helper process and the pipe to it; a lock makes callers take turns."""

    def __init__(self, reply_timeout_s: float = REPLY_TIMEOUT_S) -> None:
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self.reply_timeout_s = reply_timeout_s
        #: The helper's command line (a test swaps in one that fails or hangs).
        self.argv = [sys.executable, "-m", "lfd_study.sim.pile_draws"]

    def start(self) -> None:
        """Start the helper now (a server does at start-up, so its first preview does not
        wait for the helper's imports)."""
        with self._lock:
            self._ensure()

    def draw(self, request: _Request) -> ReachableDraw:
        """The helper's draw; one restart if the helper died, then in-process.

        A helper that gives no reply in `reply_timeout_s` is killed and the draw made here
        at once: every preview waits on this lock, so a hung helper must not hold them.
        """
        with self._lock:
            for attempt in range(2):
                try:
                    return self._ask(self._ensure(), request, self.reply_timeout_s)
                except TimeoutError:
                    log.warning("pile helper gave no reply in %.0f s; killed", self.reply_timeout_s)
                    self._stop_locked(kill=True)
                    break
                except (OSError, EOFError, pickle.UnpicklingError) as exc:
                    log.warning("pile helper failed (%s); %s", exc, ("restarting", "")[attempt])
                    self._stop_locked()
        log.warning("pile helper unavailable; drawing in the web process")
        return _run(request)

    def pid(self) -> int | None:
        proc = self._proc
        return proc.pid if proc is not None and proc.poll() is None else None

    def stop(self) -> None:
        with self._lock:
            self._stop_locked()

    def _ensure(self) -> subprocess.Popen[bytes]:
        if self._proc is not None and self._proc.poll() is None:
            return self._proc
        self._stop_locked()
        self._proc = subprocess.Popen(
            self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True
        )
        return self._proc

    @staticmethod
    def _ask(proc: subprocess.Popen[bytes], request: _Request, timeout_s: float) -> ReachableDraw:
        assert proc.stdin is not None
        assert proc.stdout is not None
        pickle.dump(request, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        proc.stdin.flush()
        # One request, one reply, written at once: nothing is buffered before it arrives.
        readable, _, _ = select.select([proc.stdout], [], [], timeout_s)
        if not readable:
            raise TimeoutError
        ok, value = pickle.load(proc.stdout)
        if not ok:
            raise value  # the sampler's own error (a wrong state-set spec), as in-process
        assert isinstance(value, ReachableDraw)
        return value

    def _stop_locked(self, *, kill: bool = False) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if kill:
            proc.kill()
        for pipe in (proc.stdin, proc.stdout):
            with contextlib.suppress(OSError):
                if pipe is not None:
                    pipe.close()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _run(request: _Request) -> ReachableDraw:
    return first_reachable(
        request.config,
        request.stream,
        request.index,
        draws=request.draws,
        stride=request.stride,
    )


_helper: HelperProcess | None = None


def use_helper_process() -> HelperProcess:
    """Draw in a helper process from now on, in this process (a web server's start-up)."""
    global _helper
    if _helper is None:
        _helper = HelperProcess()
        atexit.register(_helper.stop)
    _helper.start()
    return _helper


def uses_helper_process() -> bool:
    return _helper is not None


def draw(config: WorldConfig, stream: int, index: int, *, draws: int, stride: int) -> ReachableDraw:
    """`first_reachable`, in the helper process when this process uses one."""
    request = _Request(config, stream, index, draws, stride)
    return _run(request) if _helper is None else _helper.draw(request)


def _serve(requests: IO[bytes], replies: IO[bytes]) -> None:
    while True:
        try:
            request = pickle.load(requests)
        except EOFError:
            return  # the server closed the pipe (or died)
        reply: tuple[bool, Any]
        try:
            reply = (True, _run(request))
        except Exception as exc:  # sent back and raised there, as an in-process draw would
            reply = (False, exc)
        pickle.dump(reply, replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()


def main() -> None:
    """The helper: replies on the original stdout; anything printed goes to stderr."""
    with contextlib.suppress(AttributeError, OSError):
        os.nice(HELPER_NICENESS)
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    _serve(sys.stdin.buffer, replies)


if __name__ == "__main__":  # `python -m`: run the imported module's copy, whose classes
    from lfd_study.sim import pile_draws  # the server unpickles by their module's name

    pile_draws.main()
