"""Balanced assignment of block orders.

Two blocks alternate (AB, BA, AB, ...). More blocks use a balanced Latin square (Williams
design): each block appears once in every position and, for an even number of blocks,
follows every other block exactly once; for an odd number the mirrored rows are appended
so that first-order carry-over is balanced over 2n rows. Participant ``k`` (their
enrolment sequence number, 0-based) gets row ``k mod len(rows)``: deterministic, stored at
enrolment and never recomputed, so a refresh or a restart cannot change anyone's order.
"""

from __future__ import annotations

from collections.abc import Sequence


def balanced_latin_square(n: int) -> list[list[int]]:
    """Rows of a Williams design over ``n`` treatments (indices 0..n-1)."""
    if n < 1:
        raise ValueError("need at least one block")
    rows: list[list[int]] = []
    for r in range(n):
        row: list[int] = []
        j, h = 0, 0
        for i in range(n):
            if i < 2 or i % 2 != 0:
                val = j
                j += 1
            else:
                val = n - h - 1
                h += 1
            row.append((val + r) % n)
        rows.append(row)
    if n % 2 == 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def block_orders(block_ids: Sequence[str]) -> list[list[str]]:
    """All orders in the balanced cycle for these blocks (``[]`` orders for no blocks)."""
    if not block_ids:
        return [[]]
    if len(block_ids) == 2:
        a, b = block_ids
        return [[a, b], [b, a]]
    return [[block_ids[i] for i in row] for row in balanced_latin_square(len(block_ids))]


def order_for(block_ids: Sequence[str], enrol_seq: int) -> tuple[int, list[str]]:
    """The (row index, order) for the participant enrolled as number ``enrol_seq``."""
    orders = block_orders(block_ids)
    index = enrol_seq % len(orders)
    return index, orders[index]
