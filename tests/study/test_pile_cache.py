"""An episode's pile is drawn once and off the writer thread.

`reachable_state_json` keeps what it drew (a pure function of the study seed, the stream
and the slot), so a start finds the pile the page's preview drew; two
threads asking for the same pile at once draw it once; and an episode's start draws
nothing on the writer thread once the page's preview drew the pile.
"""

from __future__ import annotations

import threading
import time

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.api.ws.records import InputInfo
from lfd_study.api.ws.step_store import StudyTeleopStore
from lfd_study.db import unit_of_work
from lfd_study.db.engine import read_only_unit_of_work
from lfd_study.sim import pile_draws
from lfd_study.sim.config import WorldConfig
from lfd_study.study.errors import InvalidInput
from lfd_study.study.kernel import streams
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.tasks import get_current_task
from lfd_study.study.teleop import finish_trajectory, preview_state


@pytest.fixture
def draws(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, int]]:
    """Every (stream, index) actually drawn, on an empty cache."""
    monkeypatch.setattr(streams, "_piles", type(streams._piles)())
    seen: list[tuple[int, int]] = []
    real = streams._draw_reachable

    def counting(config: WorldConfig, stream: int, index: int) -> tuple[str, int]:
        seen.append((stream, index))
        return real(config, stream, index)

    monkeypatch.setattr(streams, "_draw_reachable", counting)
    return seen


def test_the_same_pile_is_drawn_once(draws: list[tuple[int, int]]) -> None:
    config = WorldConfig()
    first = streams.reachable_state_json(config, 77, 3)
    assert streams.reachable_state_json(config, 77, 3) == first
    assert draws == [(77, 3)]
    assert streams.reachable_state_json(config, 77, 4) != first
    assert draws == [(77, 3), (77, 4)]


def test_a_caller_waits_for_the_draw_already_running(
    draws: list[tuple[int, int]], monkeypatch: pytest.MonkeyPatch
) -> None:
    counting = streams._draw_reachable
    entered = threading.Event()
    proceed = threading.Event()

    def slow(config: WorldConfig, stream: int, index: int) -> tuple[str, int]:
        entered.set()
        assert proceed.wait(30)
        return counting(config, stream, index)

    monkeypatch.setattr(streams, "_draw_reachable", slow)
    results: list[tuple[str, int]] = []
    threads = [
        threading.Thread(
            target=lambda: results.append(streams.reachable_state_json(WorldConfig(), 5, 9))
        )
        for _ in range(3)
    ]
    threads[0].start()
    assert entered.wait(30)
    for t in threads[1:]:
        t.start()
    time.sleep(0.2)  # the others are waiting on the first draw, not drawing
    proceed.set()
    for t in threads:
        t.join(30)
    assert draws == [(5, 9)]
    assert len(results) == 3
    assert len(set(results)) == 1


def test_when_the_draw_fails_the_waiters_draw_for_themselves(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(streams, "_piles", type(streams._piles)())
    calls: list[int] = []

    def unreachable(config: WorldConfig, stream: int, index: int) -> tuple[str, int]:
        calls.append(index)
        raise InvalidInput("no pile within reach")

    monkeypatch.setattr(streams, "_draw_reachable", unreachable)
    for _ in range(2):
        with pytest.raises(InvalidInput, match="within reach"):
            streams.reachable_state_json(WorldConfig(), 1, 2)
    assert calls == [2, 2]  # a failure is not kept
    assert streams._drawing == {}


def test_after_the_preview_the_start_draws_nothing(
    factory: sessionmaker[Session], draws: list[tuple[int, int]]
) -> None:
    """The page's preview (read-only, off the writer) draws the pile; the episode's start,
    on the writer thread, finds it, and so does the next slot's after its own preview."""
    _, enrolments = make_study(factory, 1, "tiny.yaml")
    participant = synthetic(enrolments[0])
    walk_to(factory, participant, "hc_demos", "tiny.yaml")
    pid = participant.participant_id
    store = StudyTeleopStore(factory, committer=None)  # type: ignore[arg-type]  # begin only
    session_id = store.claim(pid)
    device = InputInfo("keyboard", "kb", {})
    seen = []
    for _ in range(2):
        with read_only_unit_of_work(factory) as s:
            task = get_current_task(s, pid)
            preview = preview_state(s, pid, task.phase_index)
        drawn = len(draws)
        start = store.begin(pid, session_id, device)
        assert len(draws) == drawn  # the start drew nothing: the preview had
        assert start.initial_state.to_json() == preview
        seen.append(preview)
        with unit_of_work(factory) as s:
            record_steps(s, start.trajectory_id, [StepIn(0, start.initial_state, (0.0, 1.0))])
            finish_trajectory(s, start.trajectory_id, success=True)
    assert len(draws) == 2
    assert seen[0] != seen[1]


def test_with_a_pile_helper_the_next_slots_pile_is_drawn_ahead(
    factory: sessionmaker[Session],
    draws: list[tuple[int, int]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A web server draws in its helper process, so it draws the next slot's pile while the
    participant works on this one (the draw itself runs in-process here: what is tested
    is that it is asked for, once, and kept for the next preview)."""
    monkeypatch.setattr(pile_draws, "uses_helper_process", lambda: True)
    _, enrolments = make_study(factory, 1, "tiny.yaml")
    participant = synthetic(enrolments[0])
    walk_to(factory, participant, "hc_demos", "tiny.yaml")
    pid = participant.participant_id
    with read_only_unit_of_work(factory) as s:
        preview_state(s, pid, get_current_task(s, pid).phase_index)
    stream, index = draws[0]
    deadline = time.monotonic() + 30
    while not any(key[1:] == (stream, index + 1) for key in streams._piles):
        assert time.monotonic() < deadline, "the next slot's pile was never drawn"
        time.sleep(0.01)
    assert draws[:2] == [(stream, index), (stream, index + 1)]
    time.sleep(0.2)
    assert draws.count((stream, index + 1)) == 1
