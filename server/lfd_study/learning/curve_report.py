"""Tables and figures of learning curves: mean ± standard error over supervisors.

`learn-curve` writes them for its points; `lfd-study ablate` summarises each cell with the
same `mean_se`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from lfd_study.learning.curves import CurvePoint, CurveSettings


def summarise(points: Sequence[CurvePoint]) -> list[dict[str, Any]]:
    """Mean ± standard error over supervisors, per algorithm and demonstration count."""
    groups: dict[tuple[str, int], list[CurvePoint]] = {}
    for p in points:
        groups.setdefault((p.algorithm, p.n_demos), []).append(p)
    out = []
    for (algorithm, n_demos), group in sorted(groups.items()):
        out.append(
            {
                "algorithm": algorithm,
                "n_demos": n_demos,
                "n_supervisors": len(group),
                **mean_se("success", [p.success_rate for p in group]),
                **{
                    k: v
                    for metric in _SUMMARISED
                    for k, v in mean_se(metric, [float(getattr(p, metric)) for p in group]).items()
                },
                **{
                    k: v
                    for metric in _INTERVENTION
                    for k, v in mean_se(
                        metric, [_or_nan(getattr(p, metric)) for p in group]
                    ).items()
                    if algorithm == "hg"
                },
            }
        )
    return out


_SUMMARISED = (
    "translation_mm",
    "rotation_rad",
    "reference_translation_mm",
    "reference_rotation_rad",
    "visited_translation_mm",
    "visited_rotation_rad",
    "stalled_steps",
    "retreat_fraction",
    "conflict_fraction",
)


#: HG's take-over statistics (None for other arms and HG's first policy).
_INTERVENTION = ("intervention_rate", "intervention_mean_steps")


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def mean_se(name: str, values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray([v for v in values if not math.isnan(v)], dtype=np.float64)
    mean = float(arr.mean()) if arr.size else math.nan
    se = float(arr.std(ddof=1) / math.sqrt(arr.size)) if arr.size > 1 else 0.0
    return {f"{name}_mean": mean, f"{name}_se": se}


def write_csv(points: Sequence[CurvePoint], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[f.name for f in fields(CurvePoint)])
        writer.writeheader()
        for p in points:
            writer.writerow(asdict(p))
    return path


def plot_curves(
    summary: Sequence[dict[str, Any]],
    path: Path,
    title: str,
    baselines: dict[str, Any] | None = None,
) -> Path:
    """Success vs demonstrations per arm (HC, RC, HG), mean ± SE (the paper's Fig. 6).

    `baselines` (`learning.baselines.Baselines.summary()`) draws the supervisor, best
    constant and random success on the same states as horizontal lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
    styles = {
        "hc": ("HC (teleoperation)", "tab:blue", "o"),
        "rc": ("RC (DAgger)", "tab:orange", "s"),
        "hg": ("HG (interventions)", "tab:green", "^"),
    }
    for algorithm, (label, colour, marker) in styles.items():
        rows = [r for r in summary if r["algorithm"] == algorithm]
        if not rows:
            continue
        x = [r["n_demos"] for r in rows]
        y = [r["success_mean"] for r in rows]
        e = [r["success_se"] for r in rows]
        ax.errorbar(x, y, yerr=e, label=label, color=colour, marker=marker, capsize=4, lw=1.8)
    if baselines is not None:
        from lfd_study.learning.baselines import draw_baselines

        draw_baselines(ax, baselines)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success on 30 held-out states")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xticks(sorted({r["n_demos"] for r in summary}))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_summary(
    settings: CurveSettings,
    points: Sequence[CurvePoint],
    seconds: float,
    path: Path,
    baselines: dict[str, Any] | None = None,
) -> dict[str, Any]:
    summary = {
        "settings": asdict(settings),
        "wall_seconds": seconds,
        "curves": summarise(points),
        "baselines": baselines,
        "points": [asdict(p) for p in points],
    }
    path.write_text(json.dumps(summary, indent=2, default=str))
    return summary
