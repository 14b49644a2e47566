"""The paper's figures, drawn from an `AnalysisResult` (and the raw input where the figure
shows raw points), each written as PNG (for a quick look) and SVG (for the paper).

Matplotlib runs on the Agg backend through an explicit `Figure` — never `pyplot` — so that
drawing in a web worker or a test neither needs a display nor leaks global figure state.
Files are written to a temporary name and renamed, so a report never links a half-written
image; SVG ids and dates are pinned so that the same study gives byte-identical SVGs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lfd_study.analysis.atomic import atomic_open
from lfd_study.analysis.compute import (
    NASA_TLX,
    AnalysisResult,
    QuestionnaireItem,
    angle_pairs,
)
from lfd_study.analysis.inputs import CONDITIONS, AnalysisInput, Condition
from lfd_study.analysis.statistics import PearsonResult

#: The paper's colours for the two conditions: teleoperation dark, retroactive teal.
COLOURS: dict[Condition, str] = {"HC": "#1f3b73", "RC": "#1a9c8f", "HG": "#c05a1c"}
FORMATS = ("png", "svg")
DPI = 150


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def save(figure: Figure, out_dir: Path, stem: str) -> list[Path]:
    """Write `stem`.png and `stem`.svg atomically; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with mpl.rc_context({"svg.hashsalt": "lfd-study", "svg.fonttype": "path"}):
        for fmt in FORMATS:
            target = out_dir / f"{stem}.{fmt}"
            metadata = {"Date": None} if fmt == "svg" else {"Software": None}
            with atomic_open(target, "wb") as handle:
                figure.savefig(handle, format=fmt, dpi=DPI, metadata=metadata)
            written.append(target)
    return written


def _empty(ax: Axes, message: str) -> None:
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def success_figure(result: AnalysisResult, baselines: Mapping[str, Any] | None = None) -> Figure:
    """Fig. 5: success rate vs number of demonstrations, HC vs RC, mean ± SE.

    `baselines` (`learning.baselines.Baselines.summary()`) adds the supervisor, best
    constant and random success on the same states as horizontal lines.
    """
    figure = _new_figure(4.8, 3.4)
    ax = figure.add_subplot()
    if baselines is not None:
        from lfd_study.learning.baselines import draw_baselines

        draw_baselines(ax, dict(baselines))
    points = result.success
    if not points:
        _empty(ax, "no evaluated policies")
        return figure
    x = np.array([p.n_demos for p in points], dtype=np.float64)
    offset = 0.006 * (float(x.max()) - float(x.min()) or 1.0)
    for condition, shift in zip(CONDITIONS, (-offset, offset), strict=True):
        summaries = [p.hc if condition == "HC" else p.rc for p in points]
        mean = np.array([s.mean for s in summaries])
        sem = np.nan_to_num(np.array([s.sem for s in summaries]))
        ax.errorbar(
            x + shift,
            mean,
            yerr=sem,
            marker="o",
            capsize=3,
            color=COLOURS[condition],
            label=f"{condition} LfD",
        )
    ax.set_xticks(x)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("number of demonstrations")
    ax.set_ylabel("success rate")
    n = max((max(p.hc.n, p.rc.n) for p in points), default=0)
    ax.set_title(f"Success vs demonstrations (mean ± SE, n = {n})", fontsize=10)
    ax.legend(frameon=False)
    ax.grid(alpha=0.3)
    return figure


def surrogate_loss_figure(result: AnalysisResult) -> Figure:
    """Table I as bars: surrogate loss per degree of freedom, HC vs RC, mean ± SE."""
    figure = _new_figure(5.6, 3.0)
    table = result.surrogate_loss
    panels = (
        (table.translation_mm, "translation (mm)"),
        (table.rotation_rad, "rotation (rad)"),
    )
    for index, (comparison, label) in enumerate(panels):
        ax = figure.add_subplot(1, 2, index + 1)
        summaries = (comparison.hc, comparison.rc)
        if all(s.n == 0 for s in summaries):
            _empty(ax, "no surrogate loss recorded")
            continue
        ax.bar(
            [0, 1],
            [s.mean for s in summaries],
            yerr=[np.nan_to_num(s.sem) for s in summaries],
            capsize=4,
            color=[COLOURS["HC"], COLOURS["RC"]],
        )
        ax.set_xticks([0, 1], ["HC", "RC"])
        ax.set_ylabel(label)
        p = comparison.paired_t.p_value
        ax.set_title(f"paired t p = {p:.3g}" if np.isfinite(p) else "paired t: n/a", fontsize=9)
    figure.suptitle("Surrogate loss on held-out demonstrations (mean ± SE)", fontsize=10)
    return figure


def _scatter(
    ax: Axes,
    xs: dict[str, np.ndarray],
    ys: dict[str, np.ndarray],
    r: PearsonResult,
    title: str,
    limit: float,
) -> None:
    for index, code in enumerate(sorted(xs)):
        ax.scatter(xs[code], ys[code], s=6, alpha=0.5, color=f"C{index % 10}", label=code)
    ax.plot([-limit, limit], [-limit, limit], color="0.5", linewidth=0.8, linestyle="--")
    ax.set_xlim(-limit * 1.05, limit * 1.05)
    ax.set_ylim(-limit * 1.05, limit * 1.05)
    ax.set_aspect("equal")
    r_text = f"r = {r.r:.2f}" if np.isfinite(r.r) else "r n/a"
    ax.set_title(f"{title}\n{r_text} (n = {r.n})", fontsize=9)
    ax.set_xlabel("teleoperation")
    ax.set_ylabel("retroactive")


def consistency_figure(data: AnalysisInput, result: AnalysisResult) -> Figure:
    """Fig. 7: normalised control angle, rotation and extension, teleop vs retroactive."""
    figure = _new_figure(10.5, 3.8)
    frames_by: dict[str, list[int]] = {}
    for index, frame in enumerate(data.consistency):
        frames_by.setdefault(frame.participant, []).append(index)
    frames = data.consistency
    panels = figure.subplots(1, 3)
    if not frames:
        for ax in panels:
            _empty(ax, "no consistency data")
        return figure
    angle_x: dict[str, np.ndarray] = {}
    angle_y: dict[str, np.ndarray] = {}
    rot_x: dict[str, np.ndarray] = {}
    rot_y: dict[str, np.ndarray] = {}
    ext_x: dict[str, np.ndarray] = {}
    ext_y: dict[str, np.ndarray] = {}
    for code, indices in frames_by.items():
        rows = [frames[i] for i in indices]
        angle_x[code], angle_y[code] = angle_pairs(rows)
        rot_x[code] = np.array([f.teleop_rotation for f in rows])
        rot_y[code] = np.array([f.retro_rotation for f in rows])
        ext_x[code] = np.array([f.teleop_extension for f in rows])
        ext_y[code] = np.array([f.retro_extension for f in rows])
    c = result.consistency
    _scatter(panels[0], angle_x, angle_y, c.angle, "normalised control angle (×π)", 1.0)
    _scatter(panels[1], rot_x, rot_y, c.rotation, "rotation (normalised)", 1.0)
    _scatter(panels[2], ext_x, ext_y, c.translation, "extension (normalised)", 1.0)
    if len(frames_by) <= 12:
        panels[2].legend(fontsize=7, frameon=False, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return figure


def overlay_figure(data: AnalysisInput, result: AnalysisResult) -> Figure:
    """Fig. 1: every HC and RC (and HG) gripper path that started from one initial state."""
    figure = _new_figure(4.6, 4.6)
    ax = figure.add_subplot()
    state = result.overlay.initial_state
    paths = [p for p in data.gripper_paths if p.initial_state == state]
    if state is None or not paths:
        _empty(ax, "no trajectories")
        return figure
    o = result.overlay
    counts: dict[Condition, int] = {"HC": o.n_hc, "RC": o.n_rc, "HG": o.n_hg}
    labelled: set[Condition] = set()
    for path in sorted(paths, key=lambda p: (p.condition, p.participant, p.trajectory)):
        xy = path.xy_cm
        n_paths = counts[path.condition]
        label = None if path.condition in labelled else f"{path.condition} ({n_paths})"
        labelled.add(path.condition)
        ax.plot(xy[:, 0], xy[:, 1], color=COLOURS[path.condition], alpha=0.6, lw=1.0, label=label)
    start = paths[0].xy_cm[0]
    ax.plot([start[0]], [start[1]], marker="o", color="k", markersize=5, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title(f"Gripper paths from initial state {state}", fontsize=9)
    ax.legend(frameon=False, fontsize=8)
    return figure


def questionnaire_figure(instrument: str, items: Sequence[QuestionnaireItem]) -> Figure:
    """One instrument's items, HC vs RC bars with SE (the raw-TLX composite last)."""
    ordered = sorted(items, key=lambda i: (i.item == "raw_tlx", i.item))
    figure = _new_figure(max(4.0, 1.0 + 0.9 * len(ordered)), 3.4)
    ax = figure.add_subplot()
    if not ordered:
        _empty(ax, "no answers")
        return figure
    x = np.arange(len(ordered), dtype=np.float64)
    width = 0.38
    for shift, condition in zip((-width / 2, width / 2), CONDITIONS, strict=True):
        summaries = [i.comparison.hc if condition == "HC" else i.comparison.rc for i in ordered]
        ax.bar(
            x + shift,
            [s.mean for s in summaries],
            width,
            yerr=[np.nan_to_num(s.sem) for s in summaries],
            capsize=3,
            color=COLOURS[condition],
            label=condition,
        )
    ax.set_xticks(x, [i.item for i in ordered], rotation=30, ha="right", fontsize=8)
    ax.set_ylim(min(i.scale_min for i in ordered), max(i.scale_max for i in ordered))
    title = "NASA-TLX" if instrument == NASA_TLX else instrument
    ax.set_title(f"{title} per condition (mean ± SE)", fontsize=10)
    ax.legend(frameon=False)
    return figure
