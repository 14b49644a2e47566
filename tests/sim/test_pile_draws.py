"""The pile helper process draws exactly the in-process piles, and never strands a caller.

A web server hands its pile draws to a helper process (`sim.pile_draws`). What it hands
out must be the in-process draw bit for bit (the streams promise the same pile for a slot
however it is drawn), its errors must be the in-process errors, and a helper that dies or
cannot start must cost a restart or an in-process draw, never an answer.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.pile_draws import HelperProcess, _Request, first_reachable
from processes import alive, wait_gone

STRIDE = 10_000_000


@pytest.fixture
def helper() -> object:
    h = HelperProcess()
    yield h
    h.stop()


def test_the_helper_draws_the_in_process_piles_bit_for_bit(helper: HelperProcess) -> None:
    """Default horizon (every pile reachable) and a 10-step one (some piles redrawn)."""
    redrawn = 0
    for config in (WorldConfig(), WorldConfig(horizon=10)):
        for index in range(8):
            expected = first_reachable(config, 41, index, draws=50, stride=STRIDE)
            assert helper.draw(_Request(config, 41, index, 50, STRIDE)) == expected
            redrawn += expected.drawn != index
    assert redrawn > 0, "no slot needed a redraw: the redraw path went untested"


def test_a_pile_out_of_reach_comes_back_as_none_with_its_gap(helper: HelperProcess) -> None:
    config = WorldConfig(horizon=1)
    drawn = helper.draw(_Request(config, 3, 0, 2, STRIDE))
    assert drawn == first_reachable(config, 3, 0, draws=2, stride=STRIDE)
    assert drawn.state_json is None
    assert drawn.drawn == STRIDE
    assert drawn.nearest_gap_cm > 0.0


def test_the_samplers_error_is_raised_as_in_process(helper: HelperProcess) -> None:
    with pytest.raises(ValueError, match="non-negative") as local:  # a seed's spawn key
        first_reachable(WorldConfig(), -1, 0, draws=1, stride=STRIDE)
    with pytest.raises(ValueError, match="non-negative") as remote:
        helper.draw(_Request(WorldConfig(), -1, 0, 1, STRIDE))
    assert str(remote.value) == str(local.value)
    assert helper.draw(_Request(WorldConfig(), 1, 0, 1, STRIDE)).state_json is not None


def test_a_killed_helper_is_restarted_and_the_draw_answers(helper: HelperProcess) -> None:
    request = _Request(WorldConfig(), 5, 2, 50, STRIDE)
    expected = helper.draw(request)
    first = helper.pid()
    assert first is not None
    os.kill(first, signal.SIGKILL)
    assert wait_gone(first, 10)
    assert helper.draw(request) == expected
    assert helper.pid() not in (None, first)


def test_a_helper_that_cannot_start_means_an_in_process_draw(helper: HelperProcess) -> None:
    helper.argv = ["/nonexistent/python", "-m", "lfd_study.sim.pile_draws"]
    request = _Request(WorldConfig(), 5, 3, 50, STRIDE)
    assert helper.draw(request) == first_reachable(WorldConfig(), 5, 3, draws=50, stride=STRIDE)
    assert helper.pid() is None


def test_a_hung_helper_is_killed_and_the_draw_made_in_process(helper: HelperProcess) -> None:
    helper.argv = [sys.executable, "-c", "import time; time.sleep(120)"]  # reads nothing
    helper.reply_timeout_s = 0.5
    request = _Request(WorldConfig(), 5, 4, 50, STRIDE)
    began = time.monotonic()
    assert helper.draw(request) == first_reachable(WorldConfig(), 5, 4, draws=50, stride=STRIDE)
    assert time.monotonic() - began < 10  # one timeout, no second wait on a fresh helper
    assert helper.pid() is None


def test_draw_uses_the_helper_only_once_a_process_asks_for_it() -> None:
    """In-process by default (the CLI, the analysis, the tests); a web server's start-up
    turns the helper on. Checked in a fresh interpreter, which the switch is global to."""
    code = (
        "from lfd_study.sim import pile_draws\n"
        "from lfd_study.sim.config import WorldConfig\n"
        "before = pile_draws.draw(WorldConfig(), 8, 1, draws=50, stride=10_000_000)\n"
        "assert pile_draws._helper is None\n"
        "helper = pile_draws.use_helper_process()\n"
        "assert helper.pid() is not None\n"
        "after = pile_draws.draw(WorldConfig(), 8, 1, draws=50, stride=10_000_000)\n"
        "assert before == after, (before, after)\n"
        "print(helper.pid())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert wait_gone(int(out.stdout.split()[-1]), 10), "the helper outlived its interpreter"


def test_the_helper_exits_when_its_server_is_killed(tmp_path: Path) -> None:
    code = (
        "import sys, time\n"
        "from lfd_study.sim import pile_draws\n"
        "print(pile_draws.use_helper_process().pid(), flush=True)\n"
        "time.sleep(120)\n"
    )
    server = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None
        helper_pid = int(server.stdout.readline())
        assert alive(helper_pid)
        server.kill()
        server.wait(timeout=10)
        assert wait_gone(helper_pid, 10), "the helper outlived a killed server"
    finally:
        if server.poll() is None:
            server.kill()
