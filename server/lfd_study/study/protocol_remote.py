"""The protocol's parts for studies run online: completion codes, checks, exclusion rules.

Kept apart from `protocol` (which imports them into its phase union and its top level) so
that the lab-study protocol reads as before; every field here is optional, and a protocol
without them runs exactly as it did.

- ``completion``: the codes a panel needs (completed, screened out, withdrawn) and the URL
  the last page sends the participant to, a template over ``{code}`` and the panel's
  parameters (``{PROLIFIC_PID}`` ...).
- ``quiz``: a comprehension quiz on the instructions; a failed attempt shows which
  answers were wrong, and after ``max_attempts`` failures the participant is screened out.
- ``device_check`` (in settings): the thresholds of the check before the first demo.
- ``exclusions``: the rules the analysis applies (its report names who and why).
"""

from __future__ import annotations

import re
import string
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: Codes a panel accepts: letters, digits, dash and underscore.
CODE_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def template_fields(template: str) -> list[str]:
    """The ``{name}`` fields of a redirect template (refusing positional or formatted ones)."""
    names = []
    for _, name, spec, conversion in string.Formatter().parse(template):
        if name is None:
            continue
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) or spec or conversion:
            raise ValueError(f"redirect template field {{{name}}} must be a plain name")
        names.append(name)
    return names


class CompletionSpec(_Model):
    code: str = Field(pattern=CODE_PATTERN)
    screen_out_code: str | None = Field(None, pattern=CODE_PATTERN)
    withdrawal_code: str | None = Field(None, pattern=CODE_PATTERN)
    #: e.g. "https://app.prolific.com/submissions/complete?cc={code}"; None: no redirect.
    redirect_url: str | None = Field(None, pattern=r"^https://[^\s]+$", max_length=2000)
    #: Seconds the completion page shows the code before it redirects.
    redirect_delay_s: float = Field(5.0, ge=0, le=120)

    @field_validator("redirect_url")
    @classmethod
    def _fields(cls, value: str | None) -> str | None:
        if value is not None:
            template_fields(value)
        return value


class DeviceCheckSpec(_Model):
    """What the browser must manage before the first demonstration."""

    min_width: int = Field(640, ge=200, le=4000)
    min_height: int = Field(480, ge=200, le=4000)
    #: Median round trip to the server over the check's pings.
    max_rtt_ms: float = Field(1000.0, gt=0, le=10_000)
    require_canvas: bool = True


class QuizQuestion(_Model):
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$", max_length=100)
    text: str = Field(min_length=1)
    options: tuple[str, ...] = Field(min_length=2, max_length=10)
    #: Index of the right option.
    correct: int = Field(ge=0)

    @model_validator(mode="after")
    def _in_range(self) -> QuizQuestion:
        if self.correct >= len(self.options):
            raise ValueError(f"correct={self.correct} but only {len(self.options)} options")
        return self


class QuizPhase(_Model):
    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$", max_length=100)
    title: str | None = None
    kind: Literal["quiz"]
    questions: tuple[QuizQuestion, ...] = Field(min_length=1, max_length=30)
    #: Failed attempts after which the participant is screened out.
    max_attempts: int = Field(3, ge=1, le=20)

    @model_validator(mode="after")
    def _unique(self) -> QuizPhase:
        ids = [q.id for q in self.questions]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate question ids in quiz {self.id!r}")
        return self


class ExclusionRules(_Model):
    """Who the analysis leaves out, decided before the data are seen (preregistration)."""

    #: Attention-check items answered wrongly, more than this excludes. None: not applied.
    max_attention_failures: int | None = Field(None, ge=0)
    #: Kept demonstrations recorded while the tab was hidden, more than this excludes.
    max_hidden_trajectories: int | None = Field(None, ge=0)


def drop_unset_remote_fields(data: dict[str, Any]) -> None:
    """Leave this module's fields out of a protocol's canonical JSON while at their default.

    They came after studies were stored: a protocol that uses none of them keeps the hash
    (and so the stored snapshot) it had before they existed.
    """
    if data.get("completion") is None:
        data.pop("completion", None)
    if data.get("exclusions") == ExclusionRules().model_dump(mode="json"):
        data.pop("exclusions", None)
    settings = data.get("settings", {})
    if settings.get("device_check") == DeviceCheckSpec().model_dump(mode="json"):
        settings.pop("device_check", None)
    phases = list(data.get("phases", ()))
    for phase in list(phases):
        phases += [leaf for block in phase.get("blocks", ()) for leaf in block.get("phases", ())]
    for phase in phases:
        for item in phase.get("items", ()):
            if isinstance(item, dict) and item.get("attention_expected", 0) is None:
                item.pop("attention_expected")
