"""Study protocols: YAML files validated by pydantic, frozen into each study as run.

A protocol is a sequence of phases; one ``counterbalanced`` phase holds blocks whose order
differs between participants. Errors name the file, the field path and the problem, so an
experimenter can fix a protocol without reading this module.

Conditions: every demonstration phase says which learning conditions' datasets it feeds.
An ``hc_demos`` phase outside the counterbalanced blocks feeds every condition of the
protocol (the paper's 20 initial teleoperated demos, the start of every learner: ``hc``
and ``rc``, and ``hg`` when the protocol has an ``hg_iterations`` phase); inside a block it
feeds that block's condition. ``rc_iterations`` feeds ``rc``, ``hg_iterations`` (the robot
drives θ_k, the participant takes over when it goes wrong: HG-DAgger) feeds ``hg``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from lfd_study.study.protocol_items import (
    TLX_ANCHORS,
    TLX_PERFORMANCE_ANCHORS,
    TLX_SUBSCALES,
    LikertItem,
    NasaTlxItem,
    QuestionItem,
    ScaleItem,
)
from lfd_study.study.protocol_remote import (
    CompletionSpec,
    ExclusionRules,
    QuizPhase,
    drop_unset_remote_fields,
)
from lfd_study.study.protocol_settings import Settings, drop_unset_later_settings

Condition = Literal["hc", "rc", "hg"]
#: Every condition there is; a protocol's own are `Protocol.conditions`.
CONDITIONS: tuple[Condition, ...] = ("hc", "rc", "hg")
#: The paper's two, every protocol's conditions (HG joins with an hg_iterations phase).
PAPER_CONDITIONS: tuple[Condition, ...] = ("hc", "rc")


class ProtocolError(ValueError):
    """A protocol file is unreadable or invalid; the message names file, field and problem."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Phase(_Model):
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$", max_length=100)
    title: str | None = None


class ConsentPhase(_Phase):
    kind: Literal["consent"]
    version: str = Field(min_length=1, max_length=50)
    text: str = Field(min_length=1)


class InstructionsPhase(_Phase):
    kind: Literal["instructions"]
    text: str = Field(min_length=1)


class WatchRobotPhase(_Phase):
    kind: Literal["watch_robot"]
    n: int = Field(1, ge=1, le=20)


class PracticeHcPhase(_Phase):
    kind: Literal["practice_hc"]
    n: int = Field(ge=1, le=50)


class PracticeRcPhase(_Phase):
    kind: Literal["practice_rc"]
    n: int = Field(ge=1, le=50)


class HcDemosPhase(_Phase):
    kind: Literal["hc_demos"]
    n: int = Field(ge=1, le=500)
    conditions: tuple[Condition, ...] | None = None


class RcIterationsPhase(_Phase):
    kind: Literal["rc_iterations"]
    iterations: int = Field(ge=1, le=50)
    n: int = Field(ge=1, le=500, description="rollouts labelled per iteration")


class HgIterationsPhase(_Phase):
    """HG-DAgger: the robot drives with θ_k; the participant holds a button to take over.

    ``speed`` is the playback rate of the robot's run relative to ``control_hz`` (1.0 real
    time, 0.5 half speed): slower gives a person more time to see a mistake coming.
    """

    kind: Literal["hg_iterations"]
    iterations: int = Field(ge=1, le=50)
    n: int = Field(ge=1, le=500, description="intervention rollouts per iteration")
    speed: float = Field(1.0, ge=0.1, le=1.0)


class QuestionnairePhase(_Phase):
    kind: Literal["questionnaire"]
    questionnaire: str = Field(min_length=1, max_length=100)
    items: tuple[QuestionItem, ...] = Field(min_length=1)

    def scale_items(self) -> list[ScaleItem]:
        out: list[ScaleItem] = []
        for item in self.items:
            if isinstance(item, NasaTlxItem):
                for i, text in TLX_SUBSCALES:
                    ends = TLX_PERFORMANCE_ANCHORS if i == "tlx_performance" else TLX_ANCHORS
                    out.append(ScaleItem(i, text, "tlx", 0, 100, 5, True, anchors=ends))
            elif isinstance(item, LikertItem):
                out.append(
                    ScaleItem(
                        item.id,
                        item.text,
                        "likert",
                        item.min,
                        item.max,
                        1,
                        True,
                        anchors=item.anchors,
                    )
                )
            else:
                out.append(
                    ScaleItem(item.id, item.text, "text", 0, 0, 0, item.required, item.max_length)
                )
        return out

    @model_validator(mode="after")
    def _unique_items(self) -> QuestionnairePhase:
        ids = [i.id for i in self.scale_items()]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"duplicate item ids {dupes}")
        return self


class ConsistencyTeleopPhase(_Phase):
    kind: Literal["consistency_teleop"]
    n: int = Field(ge=1, le=100)


class ConsistencyRelabelPhase(_Phase):
    kind: Literal["consistency_relabel"]
    source: str = Field(description="id of the consistency_teleop phase whose demos are relabelled")


class TrainEvaluatePhase(_Phase):
    kind: Literal["train_evaluate"]
    at_demos: tuple[int, ...] = Field(min_length=1)
    conditions: tuple[Condition, ...] = ("hc", "rc")


LeafPhase = Annotated[
    ConsentPhase
    | InstructionsPhase
    | WatchRobotPhase
    | PracticeHcPhase
    | PracticeRcPhase
    | HcDemosPhase
    | RcIterationsPhase
    | HgIterationsPhase
    | QuestionnairePhase
    | ConsistencyTeleopPhase
    | ConsistencyRelabelPhase
    | TrainEvaluatePhase
    | QuizPhase,
    Field(discriminator="kind"),
]


class Block(_Model):
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    condition: Condition | None = None
    phases: tuple[LeafPhase, ...] = Field(min_length=1)


class CounterbalancedPhase(_Phase):
    kind: Literal["counterbalanced"]
    blocks: tuple[Block, ...] = Field(min_length=2, max_length=8)


AnyPhase = Annotated[LeafPhase | CounterbalancedPhase, Field(discriminator="kind")]
Leaf = (
    ConsentPhase
    | InstructionsPhase
    | WatchRobotPhase
    | PracticeHcPhase
    | PracticeRcPhase
    | HcDemosPhase
    | RcIterationsPhase
    | HgIterationsPhase
    | QuestionnairePhase
    | ConsistencyTeleopPhase
    | ConsistencyRelabelPhase
    | TrainEvaluatePhase
    | QuizPhase
)
#: The phases that train a policy per iteration on the condition's data so far.
IterationPhase = RcIterationsPhase | HgIterationsPhase
ITERATION_CONDITION: dict[str, Condition] = {"rc_iterations": "rc", "hg_iterations": "hg"}


@dataclass(frozen=True)
class PlannedPhase:
    """One phase in a participant's flattened sequence (their block order applied)."""

    index: int
    phase: Leaf
    block_id: str | None
    conditions: tuple[Condition, ...]


class Protocol(_Model):
    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    version: str = Field(min_length=1, max_length=50)
    title: str = Field(min_length=1)
    description: str = ""
    settings: Settings = Settings()
    #: Online studies (protocol_remote): panel codes and redirect, exclusion rules.
    completion: CompletionSpec | None = None
    exclusions: ExclusionRules = ExclusionRules()
    phases: tuple[AnyPhase, ...] = Field(min_length=1)

    # --- structure -------------------------------------------------------------------
    @property
    def counterbalanced(self) -> CounterbalancedPhase | None:
        for p in self.phases:
            if isinstance(p, CounterbalancedPhase):
                return p
        return None

    @property
    def conditions(self) -> tuple[Condition, ...]:
        """HC and RC, and HG when any phase collects intervention rollouts."""
        hg = any(isinstance(leaf, HgIterationsPhase) for leaf, _ in self.leaves())
        return (*PAPER_CONDITIONS, "hg") if hg else PAPER_CONDITIONS

    @property
    def block_ids(self) -> tuple[str, ...]:
        cb = self.counterbalanced
        return tuple(b.id for b in cb.blocks) if cb else ()

    def plan(self, block_order: Sequence[str]) -> list[PlannedPhase]:
        """The participant's phase sequence for `block_order` (a permutation of block ids)."""
        if sorted(block_order) != sorted(self.block_ids):
            raise ValueError(
                f"block order {list(block_order)} is not a permutation of {self.block_ids}"
            )
        out: list[PlannedPhase] = []
        for p in self.phases:
            if isinstance(p, CounterbalancedPhase):
                blocks = {b.id: b for b in p.blocks}
                for bid in block_order:
                    block = blocks[bid]
                    for leaf in block.phases:
                        out.append(self._planned(len(out), leaf, block))
            else:
                out.append(self._planned(len(out), p, None))
        return out

    def _planned(self, index: int, leaf: Leaf, block: Block | None) -> PlannedPhase:
        conditions: tuple[Condition, ...] = ()
        if isinstance(leaf, HcDemosPhase):
            if leaf.conditions is not None:
                conditions = leaf.conditions
            elif block is None:
                conditions = self.conditions
            else:
                conditions = (block.condition or "hc",)
        elif isinstance(leaf, IterationPhase):
            conditions = (ITERATION_CONDITION[leaf.kind],)
        return PlannedPhase(index, leaf, block.id if block else None, conditions)

    def leaves(self) -> list[tuple[Leaf, Block | None]]:
        out: list[tuple[Leaf, Block | None]] = []
        for p in self.phases:
            if isinstance(p, CounterbalancedPhase):
                out.extend((leaf, b) for b in p.blocks for leaf in b.phases)
            else:
                out.append((p, None))
        return out

    def demos_per_condition(self) -> dict[str, int]:
        totals: dict[str, int] = dict.fromkeys(self.conditions, 0)
        for planned in self.plan(self.block_ids):
            leaf = planned.phase
            n = (
                leaf.n * leaf.iterations
                if isinstance(leaf, IterationPhase)
                else getattr(leaf, "n", 0)
            )
            for c in planned.conditions:
                totals[c] += n
        return totals

    def training_checkpoints(self) -> dict[str, tuple[int, ...]]:
        """For each condition, the dataset sizes at which a policy is trained.

        RC and HG need θ_k before iteration k (trained on the shared demos plus k·N
        rollouts); the evaluation points (``train_evaluate.at_demos``) are trained for the
        conditions they name.
        """
        points: dict[str, set[int]] = {c: set() for c in self.conditions}
        counts = {c: 0 for c in self.conditions}
        for planned in self.plan(self.block_ids):
            leaf = planned.phase
            if isinstance(leaf, IterationPhase):
                c = ITERATION_CONDITION[leaf.kind]
                for k in range(leaf.iterations):
                    points[c].add(counts[c] + k * leaf.n)
                counts[c] += leaf.iterations * leaf.n
            elif isinstance(leaf, HcDemosPhase):
                for c in planned.conditions:
                    counts[c] += leaf.n
            elif isinstance(leaf, TrainEvaluatePhase):
                for c in leaf.conditions:
                    points[c].update(leaf.at_demos)
        return {
            c: tuple(sorted(p for p in points[c] if 0 < p <= counts[c])) for c in self.conditions
        }

    def evaluation_points(self) -> dict[str, tuple[int, ...]]:
        points: dict[str, set[int]] = {c: set() for c in self.conditions}
        for leaf, _ in self.leaves():
            if isinstance(leaf, TrainEvaluatePhase):
                for c in leaf.conditions:
                    points[c].update(leaf.at_demos)
        return {c: tuple(sorted(v)) for c, v in points.items()}

    # --- validation ------------------------------------------------------------------
    @model_validator(mode="after")
    def _check_structure(self) -> Protocol:
        ids = [p.id for p in self.phases] + [leaf.id for leaf, b in self.leaves() if b is not None]
        ids += [b.id for b in (self.counterbalanced.blocks if self.counterbalanced else ())]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"phase and block ids must be unique; repeated: {dupes}")
        if sum(isinstance(p, CounterbalancedPhase) for p in self.phases) > 1:
            raise ValueError("at most one counterbalanced phase is supported")
        seen_teleop: set[str] = set()
        shared_before_rc = 0
        for leaf, block in self.leaves():
            if isinstance(leaf, ConsistencyTeleopPhase):
                seen_teleop.add(leaf.id)
            if isinstance(leaf, ConsistencyRelabelPhase) and leaf.source not in seen_teleop:
                raise ValueError(
                    f"phase {leaf.id!r}: source {leaf.source!r} is not an earlier "
                    "consistency_teleop phase"
                )
            if isinstance(leaf, HcDemosPhase) and block is None and leaf.conditions is None:
                shared_before_rc += leaf.n
            if isinstance(leaf, IterationPhase) and shared_before_rc == 0:
                raise ValueError(
                    f"phase {leaf.id!r}: {leaf.kind} needs shared hc_demos before it to train θ_0"
                )
        totals = self.demos_per_condition()
        for leaf, _ in self.leaves():
            if isinstance(leaf, TrainEvaluatePhase):
                for c in leaf.conditions:
                    if c not in totals:
                        raise ValueError(
                            f"phase {leaf.id!r}: condition {c!r} has no data in this protocol "
                            "(hg needs an hg_iterations phase)"
                        )
                    too_many = [n for n in leaf.at_demos if n > totals[c] or n < 1]
                    if too_many:
                        raise ValueError(
                            f"phase {leaf.id!r}: at_demos {too_many} not reachable for condition "
                            f"{c!r} (the protocol collects {totals[c]} demos)"
                        )
        return self

    # --- identity --------------------------------------------------------------------
    def canonical_json(self) -> str:
        data = self.model_dump(mode="json")
        drop_unset_later_settings(data["settings"])
        drop_unset_remote_fields(data)
        return json.dumps(data, sort_keys=True, separators=(",", ":"))

    def sha256(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    def phase_by_id(self, phase_id: str) -> Leaf:
        for leaf, _ in self.leaves():
            if leaf.id == phase_id:
                return leaf
        raise KeyError(phase_id)


def _format_errors(source: str, exc: ValidationError) -> str:
    lines = [f"{source}: invalid protocol ({exc.error_count()} problem(s))"]
    for err in exc.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        lines.append(f"  {source}: field {loc or '<root>'}: {err['msg']}")
    return "\n".join(lines)


def parse_protocol(text: str, source: str = "<protocol>") -> Protocol:
    """Parse and validate protocol YAML; raise :class:`ProtocolError` naming source and field."""
    try:
        data: Any = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ProtocolError(f"{source}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ProtocolError(
            f"{source}: a protocol must be a YAML mapping, got {type(data).__name__}"
        )
    try:
        return Protocol.model_validate(data)
    except ValidationError as exc:
        raise ProtocolError(_format_errors(source, exc)) from exc


def load_protocol(path: str | Path) -> tuple[Protocol, str]:
    """Load a protocol file; returns the validated protocol and its source text."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProtocolError(f"{p}: cannot read protocol: {exc.strerror}") from exc
    return parse_protocol(text, str(p)), text


def protocol_from_snapshot(snapshot: dict[str, Any]) -> Protocol:
    """Rebuild the protocol frozen into a study row."""
    return Protocol.model_validate(snapshot)
