"""How the report writes what it shows: CSV cells, numbers on the page, HTML tables.

Shared by the report's sections (`report`, `report_effects`) so that every table is
guarded against formula injection and every number reads the same way on the page.
"""

from __future__ import annotations

import csv
import html
import io
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from lfd_study.analysis.atomic import atomic_open
from lfd_study.analysis.statistics import Summary

Cell = str | int | float | None

SPREADSHEET_TRIGGERS = ("=", "+", "-", "@", "\t", "\r")


def write_text(path: Path, text: str) -> None:
    with atomic_open(path) as handle:
        handle.write(text)


def csv_cell(value: Cell) -> str:
    """Numbers as repr-exact text, missing as empty; text guarded against formula injection."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("" if math.isnan(value) else str(value))
    if value.startswith(SPREADSHEET_TRIGGERS):
        return "'" + value
    return value


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Cell]]) -> Path:
    """Write one table; every row must have one cell per header column."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"{path.name}: row has {len(row)} cells, header {len(header)}")
        writer.writerow([csv_cell(cell) for cell in row])
    write_text(path, buffer.getvalue())
    return path


def fmt(value: float | int | None, digits: int = 3) -> str:
    """Human-readable number for the page; undefined values read 'n/a', never 'nan'."""
    if value is None:
        return "n/a"
    if isinstance(value, int):
        return str(value)
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        return "∞" if value > 0 else "−∞"
    return f"{value:.{digits}g}"


def pm(summary: Summary, digits: int = 3) -> str:
    if summary.n == 0:
        return "n/a"
    return f"{fmt(summary.mean, digits)} ± {fmt(summary.sem, digits)} (n = {summary.n})"


def table_html(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(cell)}</td>" for cell in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def figure_html(stem: str, caption: str) -> str:
    return (
        f'<figure><img src="{html.escape(stem)}.svg" alt="{html.escape(caption)}">'
        f'<figcaption>{html.escape(caption)} (<a href="{html.escape(stem)}.png">PNG</a>, '
        f'<a href="{html.escape(stem)}.svg">SVG</a>)</figcaption></figure>'
    )
