"""Questionnaire items of a protocol: Likert, free text and the raw NASA-TLX, and the
`ScaleItem` each expands to (what the browser shows and the server validates answers
against, the same limits on both sides).

Kept apart from `protocol` (whose questionnaire phase holds them) so that the protocol
module stays about the study's structure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LikertItem(_Model):
    type: Literal["likert"] = "likert"
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    text: str = Field(min_length=1)
    min: int = 1
    max: int = 7
    anchors: tuple[str, str] | None = None
    #: An attention check ("select 2 here"): the one right answer.
    attention_expected: int | None = None

    @model_validator(mode="after")
    def _range(self) -> LikertItem:
        if self.max <= self.min:
            raise ValueError("max must be greater than min")
        expected = self.attention_expected
        if expected is not None and not self.min <= expected <= self.max:
            raise ValueError(f"attention_expected {expected} outside {self.min}..{self.max}")
        return self


class TextItem(_Model):
    type: Literal["text"]
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    text: str = Field(min_length=1)
    required: bool = False
    max_length: int = Field(2000, ge=1, le=20000)


class NasaTlxItem(_Model):
    """The six raw NASA-TLX subscales, 0–100 in steps of 5 (no pairwise weighting)."""

    type: Literal["nasa_tlx"]


TLX_SUBSCALES: tuple[tuple[str, str], ...] = (
    ("tlx_mental", "Mental demand: how mentally demanding was the task?"),
    ("tlx_physical", "Physical demand: how physically demanding was the task?"),
    ("tlx_temporal", "Temporal demand: how hurried or rushed was the pace of the task?"),
    ("tlx_performance", "Performance: how successful were you in accomplishing the task?"),
    (
        "tlx_effort",
        "Effort: how hard did you have to work to accomplish your level of performance?",
    ),
    (
        "tlx_frustration",
        "Frustration: how insecure, discouraged, irritated, stressed, and annoyed were you?",
    ),
)

QuestionItem = Annotated[LikertItem | TextItem | NasaTlxItem, Field(discriminator="type")]


@dataclass(frozen=True)
class ScaleItem:
    """A questionnaire item after NASA-TLX expansion: what the browser shows and the server
    validates answers against (the same limits on both sides)."""

    id: str
    text: str
    type: Literal["likert", "text", "tlx"]
    min: float
    max: float
    step: float
    required: bool
    max_length: int = 2000
    #: Labels of the scale's two ends, shown under it.
    anchors: tuple[str, str] | None = None


#: NASA-TLX scale ends: "very low"–"very high", except performance ("perfect"–"failure").
TLX_ANCHORS = ("very low", "very high")
TLX_PERFORMANCE_ANCHORS = ("perfect", "failure")
