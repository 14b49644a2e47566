"""Balanced assignment of block orders.

Two blocks alternate (AB, BA, AB, ...). More blocks use a balanced Latin square (Williams
design): each block appears once in every position and, for an even number of blocks,
follows every other block exactly once; for an odd number the mirrored rows are appended
so that first-order carry-over is balanced over 2n rows. Participant ``k`` (their
enrolment sequence number, 0-based) gets row ``k mod len(rows)``: deterministic, stored at
enrolment and never recomputed, so a refresh or a restart cannot change anyone's order.

Three conditions (HC, RC, HG) give 6 rows, all six permutations: every condition twice in
every position and every ordered pair twice. Ten participants therefore cannot be fully
balanced: participants 1–6 take rows 0–5 and participants 7–10 rows 0–3 again
(:func:`assignment_table`), so rows 0–3 are used twice and rows 4–5 once; positions stay
balanced within the first six and within any multiple of six. The row is stored with each
participant (``order_assignments.order_index``).

Participants who enrol themselves (or withdraw) break the "k-th enrolled gets row k"
cycle: :func:`next_balanced_order` instead hands out the least-used row given the rows
already in use, so a study stays as balanced as its head count allows whatever the
enrolment path. For an uninterrupted sequence both give the same rows.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence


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


def assignment_table(block_ids: Sequence[str], n_participants: int) -> list[tuple[int, list[str]]]:
    """(row index, order) for participants 0..n-1 enrolled in sequence (what a study
    stores at enrolment); e.g. 10 participants over 3 blocks use rows 0–5, then 0–3."""
    if n_participants < 0:
        raise ValueError("the number of participants cannot be negative")
    return [order_for(block_ids, k) for k in range(n_participants)]


def next_balanced_order(
    block_ids: Sequence[str], used_rows: Iterable[int | None]
) -> tuple[int, list[str]]:
    """The least-used row of the balanced design given the rows already in use.

    `used_rows` are the row indices of the participants who count (e.g. enrolled and not
    withdrawn); ``None`` entries (an experimenter's override outside the design) and rows
    outside the design are ignored. Ties go to the lowest row index, so an uninterrupted
    sequence of calls hands out rows 0, 1, 2, ... exactly as :func:`order_for` does.
    """
    orders = block_orders(block_ids)
    counts = Counter(r for r in used_rows if r is not None and 0 <= r < len(orders))
    fewest = min(counts.get(i, 0) for i in range(len(orders)))
    index = next(i for i in range(len(orders)) if counts.get(i, 0) == fewest)
    return index, orders[index]
