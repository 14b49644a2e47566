"""The ablation's table (CSV + markdown) and figure, from its rows so far.

Per cell: HC and RC success at every demonstration count (mean ± SE over seeds); the gap
at the last count (HC − RC, paired by seed, mean ± SE); the share of the baseline's gap
the cell closes; and the diagnostics at the last count (`learning.diagnostics`): stalled
steps in the 30 evaluation rollouts, the fraction of retreat labels in the policy's
training data, and the fraction of near-identical frame pairs with conflicting labels.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lfd_study.learning.ablation import CELLS_BY_NAME, AblationRow
from lfd_study.learning.curve_report import mean_se

BASELINE = "baseline"


def summarise_cells(rows: Sequence[AblationRow]) -> list[dict[str, Any]]:
    """One summary per cell, in the order of `CELLS` (merged runs read the same way)."""
    known = list(CELLS_BY_NAME)
    order = sorted(
        dict.fromkeys(r.cell for r in rows),
        key=lambda c: known.index(c) if c in known else len(known),
    )
    counts = sorted({r.point.n_demos for r in rows})
    last = counts[-1] if counts else 0
    out = []
    for cell in order:
        mine = [r for r in rows if r.cell == cell]
        summary: dict[str, Any] = {
            "cell": cell,
            "change": CELLS_BY_NAME[cell].change if cell in CELLS_BY_NAME else "",
            "seeds": len({r.seed for r in mine}),
        }
        for algorithm in ("hc", "rc"):
            for n in counts:
                values = [
                    r.point.success_rate
                    for r in mine
                    if r.point.algorithm == algorithm and r.point.n_demos == n
                ]
                stats = mean_se("s", values)
                summary[f"{algorithm}_{n}"] = stats["s_mean"]
                summary[f"{algorithm}_{n}_se"] = stats["s_se"]
            at_last = [
                r.point for r in mine if r.point.algorithm == algorithm and r.point.n_demos == last
            ]
            for metric in ("stalled_steps", "retreat_fraction", "conflict_fraction"):
                summary[f"{algorithm}_{metric}"] = mean_se(
                    "m", [float(getattr(p, metric)) for p in at_last]
                )["m_mean"]
        gaps = _paired_gaps(mine, last)
        stats = mean_se("g", gaps)
        summary["gap"], summary["gap_se"] = stats["g_mean"], stats["g_se"]
        out.append(summary)
    base = next((s for s in out if s["cell"] == BASELINE), None)
    for s in out:
        closed = math.nan
        if base is not None and base["gap"] > 0 and not math.isnan(s["gap"]):
            closed = 1.0 - s["gap"] / base["gap"]
        s["gap_closed"] = closed
    return out


def _paired_gaps(rows: Sequence[AblationRow], n: int) -> list[float]:
    by_seed: dict[int, dict[str, float]] = {}
    for r in rows:
        if r.point.n_demos == n:
            by_seed.setdefault(r.seed, {})[r.point.algorithm] = r.point.success_rate
    return [v["hc"] - v["rc"] for v in by_seed.values() if "hc" in v and "rc" in v]


def write_table(summary: Sequence[dict[str, Any]], csv_path: Path, md_path: Path) -> None:
    """The summary as CSV (every field) and as a markdown table (the headline fields)."""
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    if summary:
        names = list(summary[0])
        with csv_path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=names)
            writer.writeheader()
            writer.writerows(summary)
    md_path.write_text(markdown_table(summary))


def markdown_table(summary: Sequence[dict[str, Any]]) -> str:
    if not summary:
        return "(no finished cell yet)\n"
    counts = sorted(int(k[3:]) for k in summary[0] if k.startswith("hc_") and k[3:].isdigit())
    head = ["cell", "change", "seeds"]
    head += [f"HC {n}" for n in counts] + [f"RC {n}" for n in counts]
    head += ["gap", "closed", "stalled RC / HC", "retreat RC / HC", "conflicts RC / HC"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for s in summary:
        cells = [s["cell"], s["change"], str(s["seeds"])]
        for algorithm in ("hc", "rc"):
            cells += [
                f"{s[f'{algorithm}_{n}']:.2f} ± {s[f'{algorithm}_{n}_se']:.2f}" for n in counts
            ]
        cells.append(f"{s['gap']:+.2f} ± {s['gap_se']:.2f}")
        cells.append("—" if math.isnan(s["gap_closed"]) else f"{100 * s['gap_closed']:.0f} %")
        cells.append(f"{s['rc_stalled_steps']:.0f} / {s['hc_stalled_steps']:.0f}")
        cells.append(f"{s['rc_retreat_fraction']:.3f} / {s['hc_retreat_fraction']:.3f}")
        cells.append(f"{s['rc_conflict_fraction']:.3f} / {s['hc_conflict_fraction']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_cells(summary: Sequence[dict[str, Any]], path: Path, title: str) -> Path:
    """Left: HC and RC success at the last count per cell (± SE); right: RC's diagnostics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = sorted(int(k[3:]) for k in summary[0] if k.startswith("hc_") and k[3:].isdigit())
    last = counts[-1]
    names = [s["cell"] for s in summary]
    y = np.arange(len(names))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 0.45 * len(names) + 1.6), dpi=120)
    for offset, algorithm, colour, label in (
        (-0.18, "hc", "tab:blue", "HC"),
        (0.18, "rc", "tab:orange", "RC (DAgger)"),
    ):
        values = [s[f"{algorithm}_{last}"] for s in summary]
        errors = [s[f"{algorithm}_{last}_se"] for s in summary]
        left.barh(y + offset, values, 0.36, xerr=errors, color=colour, label=label, capsize=3)
    left.set_yticks(y, names)
    left.invert_yaxis()
    left.set_xlim(0, 1)
    left.set_xlabel(f"success on 30 held-out states at {last} demos")
    left.legend(loc="lower right", fontsize=8)
    left.grid(axis="x", alpha=0.3)
    right.barh(
        y - 0.18,
        [s["rc_retreat_fraction"] for s in summary],
        0.36,
        color="tab:red",
        label="retreat labels (RC data)",
    )
    right.barh(
        y + 0.18,
        [s["rc_conflict_fraction"] for s in summary],
        0.36,
        color="tab:purple",
        label="conflicting near-identical pairs",
    )
    stalls = right.twiny()
    stalls.plot([s["rc_stalled_steps"] for s in summary], y, "ko", label="RC stalled steps")
    stalls.set_xlabel("stalled steps in 30 RC rollouts (dots)")
    stalls.set_xlim(left=0, right=max(10.0, *(1.1 * s["rc_stalled_steps"] for s in summary)))
    right.set_yticks(y, [])
    right.invert_yaxis()
    right.set_xlabel("fraction (bars)")
    right.legend(loc="lower right", fontsize=7)
    right.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(rows: Sequence[AblationRow], out: Path, title: str) -> list[dict[str, Any]]:
    """ablation.csv, ablation.md and ablation.png in `out`, from the rows so far."""
    summary = summarise_cells(rows)
    write_table(summary, out / "ablation.csv", out / "ablation.md")
    if summary:
        plot_cells(summary, out / "ablation.png", title)
    return summary
