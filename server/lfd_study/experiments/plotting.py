"""Figures for the experiments: mean ± SE curves, drawn off-screen (matplotlib Agg).

A figure is where a reader compares HC and RC at a glance, so every experiment draws the
same way: one panel per setting, one line per algorithm, error bars = SE of the mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

COLOURS = {"hc": "tab:orange", "rc": "tab:blue"}


@dataclass(frozen=True)
class Curve:
    """One line of a panel; `se` = None draws it without error bars (e.g. a bound)."""

    label: str
    x: np.ndarray
    mean: np.ndarray
    se: np.ndarray | None = None
    colour: str | None = None
    style: str = "-"


@dataclass(frozen=True)
class Panel:
    title: str
    xlabel: str
    ylabel: str
    curves: Sequence[Curve]
    reference: float | None = None
    """A horizontal line, e.g. the supervisor's normalised performance 1.0."""
    yscale: str = "linear"
    """"log" shows small probabilities (zeros are left out of a log axis)."""


def save_panels(path: Path, panels: Sequence[Panel], suptitle: str) -> Path:
    """Draw `panels` side by side and save a PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.8), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        for curve in panel.curves:
            if curve.se is None:
                ax.plot(curve.x, curve.mean, curve.style, color=curve.colour, label=curve.label)
            else:
                ax.errorbar(
                    curve.x,
                    curve.mean,
                    yerr=curve.se,
                    fmt=curve.style,
                    color=curve.colour,
                    capsize=2,
                    label=curve.label,
                )
        if panel.reference is not None:
            ax.axhline(panel.reference, color="grey", linestyle=":", label="supervisor")
        ax.set_yscale(panel.yscale)
        ax.set_title(panel.title)
        ax.set_xlabel(panel.xlabel)
        ax.set_ylabel(panel.ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
