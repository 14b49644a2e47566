"""`lfd-study ablate`: noiseless HC-vs-RC curves under one controlled change per cell.

With a noiseless supervisor that labels every state it is shown, RC (DAgger) fell behind
HC and got *worse* with more data. Each cell changes one thing against the product's
defaults (the `fast` preset, binary view, MSE head, fixed epochs, planning supervisor,
β = 0, retraining from scratch) and reruns both curves on the same training streams, so
that the change in the gap is the change's doing:

- input resolution (64 and 125 px; 250 px is the `paper` preset and wants a GPU);
- observation: a richer view (the arm drawn) and the exact state vector with an MLP,
  which takes perception out of the question;
- training length (half the epochs) and early stopping on reserved supervisor demos;
- DAgger's β-mixing and fine-tuning instead of retraining;
- the committed supervisor (never retreats) and a two-mode (binned) head, alone and
  together: how much of the gap the retreat labels and the unimodal head explain.

Cells run in order of importance, each over all its seeds; seed k is training stream k
of `learn-curve` (supervisor k), so the `committed` cell at 3 seeds *is* `learn-curve
--supervisor committed --hc-noise none --rc-noise none`. Every policy's point is appended
and re-summarised as soon as it is measured, so that a partial run is a usable table.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import torch

from lfd_study.learning.curve_supervisors import SupervisorKind
from lfd_study.learning.curves import (
    CurveCaches,
    CurveFitter,
    CurvePoint,
    CurveSettings,
    FitterFactory,
    cnn_fitter_factory,
    run_learning_curves,
)
from lfd_study.learning.loops import Aggregate, Retrain
from lfd_study.learning.presets import FAST, PAPER_RESOLUTION, CnnConfig
from lfd_study.learning.singulation import CnnFitter
from lfd_study.learning.training import ProgressCallback
from lfd_study.learning.variants import RichViewFitter, StateFitter
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Control
from lfd_study.sim.state import SceneState

Observation = Literal["binary", "rich", "state"]


@dataclass(frozen=True)
class Cell:
    """One controlled change against the product's defaults (empty: the baseline)."""

    name: str
    change: str
    supervisor: SupervisorKind = "planning"
    observation: Observation = "binary"
    preset: dict[str, Any] = field(default_factory=dict)
    beta: float = 0.0
    retrain: Retrain = "scratch"
    needs_gpu: bool = False

    def config(self) -> CnnConfig:
        """The `fast` preset with this cell's overrides."""
        if not self.preset:
            return FAST
        return dataclasses.replace(FAST, name=f"fast/{self.name}", **self.preset)


def _pixels(resolution: int) -> dict[str, Any]:
    return {"resolution": resolution, "input_scale": PAPER_RESOLUTION / resolution}


CELLS: tuple[Cell, ...] = (
    Cell("baseline", "product defaults"),
    Cell("committed", "committed supervisor", supervisor="committed"),
    Cell("bins", "two-mode (binned) head", preset={"head": "bins"}),
    Cell(
        "committed+bins",
        "committed supervisor and binned head",
        supervisor="committed",
        preset={"head": "bins"},
    ),
    Cell("state-mlp", "exact state vector, MLP", observation="state"),
    Cell(
        "committed-retract",
        "committed supervisor that retracts straight when past its push",
        supervisor="committed-retract",
    ),
    Cell("rich-view", "binary view with the arm drawn", observation="rich"),
    Cell("beta-0.5", "DAgger β = 0.5", beta=0.5),
    Cell("finetune", "fine-tune instead of retrain", retrain="finetune"),
    Cell("epochs-25", "half the training (25 epochs)", preset={"max_epochs": 25}),
    Cell(
        "early-stop",
        "best epoch on reserved supervisor demos, ≥ 10",
        preset={"selection": "best", "min_restore_epoch": 10, "min_epochs": 20, "patience": 10},
    ),
    Cell("64px", "64 px input", preset=_pixels(64)),
    Cell("epochs-100", "twice the training (100 epochs)", preset={"max_epochs": 100}),
    Cell("125px", "125 px input", preset=_pixels(125)),
    Cell("250px", "250 px input (the paper's)", preset=_pixels(250), needs_gpu=True),
)
CELLS_BY_NAME = {c.name: c for c in CELLS}
#: What `lfd-study ablate` runs unless told otherwise: the cells that attribute the gap,
#: at the paper's scale, within ~35 minutes of a shared 2-core CPU at 2 seeds (one cell
#: costs 4-9 minutes there; see docs/ablation.md). The rest run with `--cells`, at a
#: smaller scale (`--initial-demos 10 --rollouts 10`) to fit the same budget.
DEFAULT_CELLS: tuple[str, ...] = ("baseline", "committed", "bins", "committed+bins", "state-mlp")


@dataclass(frozen=True)
class AblationSettings:
    """The grid: cells × seeds, each a pair of noiseless HC and RC curves."""

    cells: tuple[str, ...] = DEFAULT_CELLS
    seeds: int = 2
    initial_demos: int = 20
    iterations: int = 2
    rollouts_per_iteration: int = 20
    threads: int = 1

    def __post_init__(self) -> None:
        unknown = [c for c in self.cells if c not in CELLS_BY_NAME]
        if unknown:
            raise ValueError(f"unknown cells {unknown}; known: {list(CELLS_BY_NAME)}")
        if self.seeds < 1:
            raise ValueError("seeds must be ≥ 1")

    def curve(self, cell: Cell) -> CurveSettings:
        return CurveSettings(
            supervisors=self.seeds,
            initial_demos=self.initial_demos,
            iterations=self.iterations,
            rollouts_per_iteration=self.rollouts_per_iteration,
            preset=cell.config().name,
            hc_noise="none",
            rc_noise="none",
            beta=cell.beta,
            retrain=cell.retrain,
            supervisor=cell.supervisor,
            seed=0,
            threads=self.threads,
            visited_stride=20,
        )


@dataclass(frozen=True)
class AblationRow:
    """One policy of one (cell, seed)."""

    cell: str
    seed: int
    point: CurvePoint

    def flat(self) -> dict[str, Any]:
        return {"cell": self.cell, "seed": self.seed, **asdict(self.point)}


def fitter_factory(cell: Cell, threads: int) -> FitterFactory:
    """The fitter of a cell: the CNN (binary or rich view) or the exact-state MLP."""
    if cell.observation == "state":

        def make_state(
            config: WorldConfig,
            seed: int,
            progress: ProgressCallback,
            selection: Aggregate[SceneState, Control] | None,
        ) -> CurveFitter:
            return StateFitter(config, seed)

        return make_state
    kind = RichViewFitter if cell.observation == "rich" else CnnFitter
    return cnn_fitter_factory(cell.config(), threads, kind)


PointsCallback = Callable[[Sequence[AblationRow]], None]
EventCallback = Callable[[str], None]


def run_ablation(
    settings: AblationSettings,
    config: WorldConfig | None = None,
    *,
    on_event: EventCallback | None = None,
    on_rows: PointsCallback | None = None,
) -> list[AblationRow]:
    """Every cell in turn, all seeds each; `on_rows` gets all rows after each policy."""
    config = WorldConfig() if config is None else config
    caches = CurveCaches()
    rows: list[AblationRow] = []
    cells = [CELLS_BY_NAME[name] for name in settings.cells]
    runnable = [c for c in cells if not c.needs_gpu or torch.cuda.is_available()]
    for cell in cells:
        if cell not in runnable and on_event is not None:
            on_event(f"{cell.name}: skipped, needs a GPU and none is available")
    for number, cell in enumerate(runnable, 1):
        started = time.perf_counter()
        label = f"[{number}/{len(runnable)}] {cell.name}"

        def event(text: str, done: int, total: int, label: str = label) -> None:
            if on_event is not None:
                on_event(f"{label} ({done}/{total} policies): {text}")

        def point(p: CurvePoint, cell: Cell = cell) -> None:
            rows.append(AblationRow(cell.name, p.supervisor, p))
            if on_rows is not None:
                on_rows(rows)

        run_learning_curves(
            settings.curve(cell),
            config,
            event,
            fitter_factory=fitter_factory(cell, settings.threads),
            caches=caches,
            on_point=point,
        )
        if on_event is not None:
            on_event(f"{label}: done in {time.perf_counter() - started:.0f} s")
    return rows


def read_points(path: Path) -> list[AblationRow]:
    """Rows written by `write_points` (to merge or re-summarise runs)."""
    types = {f.name: f.type for f in fields(CurvePoint)}
    rows = []
    with path.open(newline="") as handle:
        for raw in csv.DictReader(handle):
            values: dict[str, Any] = {}
            for name, kind in types.items():
                text = raw[name]
                if kind == "int":
                    values[name] = int(text)
                elif kind in ("float", "float | None"):
                    values[name] = float(text) if text != "" else None
                else:
                    values[name] = text
            rows.append(AblationRow(raw["cell"], int(raw["seed"]), CurvePoint(**values)))
    return rows


def write_points(rows: Sequence[AblationRow], path: Path) -> Path:
    """Every policy's row (cell, seed and the curve point's fields)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    names = ["cell", "seed", *(f.name for f in fields(CurvePoint))]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=names)
        writer.writeheader()
        for row in rows:
            writer.writerow(row.flat())
    tmp.replace(path)
    return path
