"""A simulated comparison beside its null run: how much of HC − RC the noise models explain.

In a simulated study the synthetic participants' retroactive labels are noisier than their
teleoperation (that is the paper's hypothesis, calibrated by `lfd-study calibrate`). The
null run repeats the study with the same participants, seeds and states but *identical*
noise in both conditions (each relabels exactly as they teleoperate). Whatever HC − RC gap
remains there is not the people's doing: it is the learner, the benchmark or where RC's
states come from. So every simulated comparison is reported with its null beside it, and
the gap attributable to the label model is the difference of the two.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from lfd_study.analysis.compute import SuccessPoint
from lfd_study.analysis.paired import PairedDifference
from lfd_study.analysis.report_format import Cell, fmt, table_html, write_csv
from lfd_study.analysis.statistics import summarize


@dataclass(frozen=True)
class NullRow:
    """One demonstration count: the study's HC − RC, the null run's, and their means."""

    n_demos: int
    hc: float
    rc: float
    difference: PairedDifference
    null_hc: float
    null_rc: float
    null_difference: PairedDifference

    @property
    def attributable(self) -> float:
        """The part of the gap the label model explains: study gap − null gap."""
        return self.difference.mean - self.null_difference.mean


def null_rows(study: Sequence[SuccessPoint], null: Sequence[SuccessPoint]) -> tuple[NullRow, ...]:
    """Pair the study's and the null run's success points by demonstration count."""
    by_count = {p.n_demos: p for p in null}
    return tuple(
        NullRow(
            p.n_demos,
            p.hc.mean,
            p.rc.mean,
            p.paired.difference,
            by_count[p.n_demos].hc.mean,
            by_count[p.n_demos].rc.mean,
            by_count[p.n_demos].paired.difference,
        )
        for p in study
        if p.n_demos in by_count
    )


def _ci(d: PairedDifference) -> str:
    return f"{fmt(d.mean)} [{fmt(d.t_ci_low)}, {fmt(d.t_ci_high)}]"


def null_lines(rows: Sequence[NullRow]) -> list[str]:
    """One text line per demonstration count (the CLI prints them)."""
    return [
        f"{r.n_demos:>4} demos: HC {r.hc:.3f} RC {r.rc:.3f} gap {_ci(r.difference)} | "
        f"null HC {r.null_hc:.3f} RC {r.null_rc:.3f} gap {_ci(r.null_difference)} | "
        f"label model explains {fmt(r.attributable)}"
        for r in rows
    ]


def null_html(rows: Sequence[NullRow], null_study: str) -> str:
    """The report's section for a study with a null run."""
    header = [
        "demos",
        "HC",
        "RC",
        "HC − RC [95 % t CI]",
        "null HC",
        "null RC",
        "null HC − RC [95 % t CI]",
        "gap − null gap",
    ]
    body = [
        [
            str(r.n_demos),
            fmt(r.hc),
            fmt(r.rc),
            _ci(r.difference),
            fmt(r.null_hc),
            fmt(r.null_rc),
            _ci(r.null_difference),
            fmt(r.attributable),
        ]
        for r in rows
    ]
    text = (
        f"Null run: study {null_study}, the same synthetic participants, seeds and states "
        "with identical noise in both conditions. Its HC − RC gap is what the learner and the "
        "sampling produce without any difference between teleoperation and labelling."
    )
    return "\n".join(
        [
            "<h2>Simulated comparison beside its null run</h2>",
            f"<p>{html.escape(text)}</p>",
            table_html(header, body),
        ]
    )


def null_table(rows: Sequence[NullRow], out: Path) -> Path:
    """null_comparison.csv."""
    cells: list[list[Cell]] = [
        [
            r.n_demos,
            r.hc,
            r.rc,
            r.difference.mean,
            r.difference.t_ci_low,
            r.difference.t_ci_high,
            r.null_hc,
            r.null_rc,
            r.null_difference.mean,
            r.null_difference.t_ci_low,
            r.null_difference.t_ci_high,
            r.attributable,
        ]
        for r in rows
    ]
    header = [
        "n_demos",
        "hc",
        "rc",
        "diff",
        "diff_ci_low",
        "diff_ci_high",
        "null_hc",
        "null_rc",
        "null_diff",
        "null_diff_ci_low",
        "null_diff_ci_high",
        "diff_minus_null_diff",
    ]
    return write_csv(out / "null_comparison.csv", header, cells)


def seeds_lines(
    studies: Sequence[Sequence[SuccessPoint]], nulls: Sequence[Sequence[SuccessPoint]] | None
) -> list[str]:
    """HC − RC per demonstration count over seeds (one study per seed): mean ± SE of the
    seeds' gaps, and of their null runs' gaps when given — a simulated claim rests on the
    spread over seeds, not on one draw of participants, states and training."""
    lines = []
    counts = sorted({p.n_demos for points in studies for p in points})
    for n in counts:
        gaps = [p.paired.difference.mean for points in studies for p in points if p.n_demos == n]
        g = summarize(gaps)
        line = f"{n:>4} demos, {g.n} seeds: gap {fmt(g.mean)} ± {fmt(g.sem)} (SE over seeds)"
        if nulls is not None:
            null_gaps = [
                p.paired.difference.mean for points in nulls for p in points if p.n_demos == n
            ]
            z = summarize(null_gaps)
            line += f"; null gap {fmt(z.mean)} ± {fmt(z.sem)}"
        lines.append(line)
    return lines
