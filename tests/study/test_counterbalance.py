"""Balanced, deterministic block orders."""

from __future__ import annotations

from collections import Counter

import pytest

from lfd_study.study.counterbalance import (
    assignment_table,
    balanced_latin_square,
    block_orders,
    next_balanced_order,
    order_for,
)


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


def test_three_conditions_use_all_six_orders_and_ten_participants_map_as_stated() -> None:
    blocks = ["hc", "rc", "hg"]
    orders = block_orders(blocks)
    assert len(orders) == 6
    assert len({tuple(o) for o in orders}) == 6
    table = assignment_table(blocks, 10)
    assert [row for row, _ in table] == [0, 1, 2, 3, 4, 5, 0, 1, 2, 3]
    assert [order for _, order in table] == [orders[r] for r in [0, 1, 2, 3, 4, 5, 0, 1, 2, 3]]


def test_next_balanced_order_fills_the_least_used_row() -> None:
    blocks = ["hc", "rc", "hg"]
    used: list[int | None] = []
    for k in range(8):  # an uninterrupted sequence is order_for's cycle
        row, order = next_balanced_order(blocks, used)
        assert (row, order) == order_for(blocks, k)
        used.append(row)
    # participants in rows 2 and 4 withdrew: their rows are handed out again first
    remaining = [r for r in used if r not in (2, 4)] + [None]
    assert next_balanced_order(blocks, remaining)[0] == 2
    assert next_balanced_order(blocks, [*remaining, 2])[0] == 4
    assert next_balanced_order(blocks, [*remaining, 2, 4])[0] == 2
    assert next_balanced_order(["a", "b"], [0, 0, 1, 7])[0] == 1
