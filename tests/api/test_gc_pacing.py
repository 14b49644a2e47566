"""The event-loop-paced garbage collector: off while started, collecting when due."""

from __future__ import annotations

import asyncio
import gc
import weakref

import pytest

from lfd_study.api.gc_pacing import GcPacer, collect_if_due


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def _make_cycle() -> weakref.ref[_Node]:
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    return weakref.ref(a)


def test_collect_if_due_follows_the_thresholds() -> None:
    old = gc.get_threshold()
    gc.disable()
    try:
        gc.collect()
        gc.set_threshold(10**9, 10, 10)
        assert collect_if_due() is None
        gc.set_threshold(1, 10, 10)
        garbage = [_Node() for _ in range(5)]
        assert collect_if_due() == 0
        del garbage
    finally:
        gc.set_threshold(*old)
        gc.enable()


def test_pacer_disables_automatic_collection_and_collects_cycles() -> None:
    async def scenario() -> None:
        assert gc.isenabled()
        pacer = GcPacer(interval_s=0.005)
        pacer.start()
        assert pacer.running
        assert not gc.isenabled()
        ref = _make_cycle()
        # Keep enough objects alive to pass the young generation's threshold (counts are
        # allocations net of frees); with automatic collection off only the pacer collects.
        survivors = [_Node() for _ in range(gc.get_threshold()[0] * 2)]
        for _ in range(200):
            if ref() is None:
                break
            await asyncio.sleep(0.005)
        assert ref() is None, "the cycle was never collected"
        del survivors
        await pacer.stop()
        assert not pacer.running
        assert gc.isenabled()

    asyncio.run(scenario())


def test_pacer_rejects_a_non_positive_interval() -> None:
    with pytest.raises(ValueError, match="positive"):
        GcPacer(interval_s=0)
