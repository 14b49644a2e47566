"""Balanced, deterministic block orders."""

from __future__ import annotations

from collections import Counter

import pytest

from lfd_study.study.counterbalance import balanced_latin_square, block_orders, order_for


def test_two_blocks_alternate() -> None:
    orders = [order_for(["hc", "rc"], k)[1] for k in range(10)]
    assert orders[0] == ["hc", "rc"]
    assert orders[1] == ["rc", "hc"]
    assert Counter(tuple(o) for o in orders) == {("hc", "rc"): 5, ("rc", "hc"): 5}


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_latin_square_is_balanced(n: int) -> None:
    rows = balanced_latin_square(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    for position in range(n):  # every block equally often in every position
        counts = Counter(row[position] for row in rows)
        assert len(set(counts.values())) == 1
        assert len(counts) == n
    # first-order carry-over: every ordered pair (a then b) equally often
    pairs = Counter((row[i], row[i + 1]) for row in rows for i in range(n - 1))
    assert len(pairs) == n * (n - 1)
    assert len(set(pairs.values())) == 1


def test_orders_are_deterministic() -> None:
    assert block_orders(list("abcd")) == block_orders(list("abcd"))
    assert order_for(list("abc"), 7) == order_for(list("abc"), 7)
    assert order_for([], 3) == (0, [])
