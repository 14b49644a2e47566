"""A protocol's `settings:` block: rates, bounds, limits and rules every phase shares.

Kept apart from the phase grammar (`study.protocol`) because most of the engine, the
workers and the learner need only these. Some settings came after studies were stored:
:func:`drop_unset_later_settings` leaves them out of the canonical JSON while at their
default, so every stored snapshot keeps its hash (pinned in tests/study/test_protocol.py).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from lfd_study.sim.initial_states import HELD_OUT_SET
from lfd_study.study.protocol_remote import DeviceCheckSpec


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


DEFAULT_LATENCY_FLAG_MS = 250.0


class ControlBoundsSpec(_Model):
    rotation_deg: float = Field(1.5, gt=0, le=45)
    extension_cm: float = Field(1.0, gt=0, le=20)


class JobRetryRule(_Model):
    """How often a training or evaluation job is tried before it fails for good, and the
    back-off before each retry (`backoff_s` · 2^(retry-1), at most 10 minutes). A job that
    failed for good waits for the experimenter (dashboard Retry, `lfd-study jobs retry`)."""

    max_attempts: int = Field(3, ge=1, le=20)
    backoff_s: float = Field(5.0, ge=0, le=600)


class LabellingRule(_Model):
    """When an RC rollout counts as labelled: the fraction of its steps with a label."""

    min_fraction: float = Field(1.0, gt=0, le=1)


class Settings(_Model):
    control_hz: float = Field(10.0, gt=0, le=60)
    horizon: int = Field(100, ge=1, le=2000)
    control_bounds: ControlBoundsSpec = ControlBoundsSpec()
    playback_speed: float = Field(0.5, gt=0, le=4)
    allow_hc_redo: bool = True
    max_hc_attempts: int = Field(3, ge=1, le=20)
    policy_preset: str = Field("fast", min_length=1)
    #: The simulator's held-out set, the only evaluation set there is (named by the sim).
    evaluation_set: str = HELD_OUT_SET
    labelling: LabellingRule = LabellingRule()
    device_check: DeviceCheckSpec = DeviceCheckSpec()
    jobs: JobRetryRule = JobRetryRule()
    seed: int = Field(2017, ge=0, lt=2**31)
    #: A participant whose round trip per step has a 95th percentile above this (ms) is
    #: flagged in the report (latency is a covariate of their data); unset: 250 ms.
    latency_p95_flag_ms: float | None = Field(None, gt=0, le=10_000)

    @property
    def latency_flag_ms(self) -> float:
        return (
            DEFAULT_LATENCY_FLAG_MS
            if self.latency_p95_flag_ms is None
            else self.latency_p95_flag_ms
        )

    @field_validator("evaluation_set")
    @classmethod
    def _known_set(cls, value: str) -> str:
        if value != HELD_OUT_SET:
            raise ValueError(f"the evaluation set is {HELD_OUT_SET!r}")
        return value


def drop_unset_later_settings(settings: dict[str, Any]) -> None:
    """Leave the settings added after studies were stored out of `settings` (a canonical
    JSON dump) while at their default: the latency flag while unset, the retry rule while
    at its default. (The device check is an online-study field: `protocol_remote`.)"""
    if settings.get("latency_p95_flag_ms") is None:
        settings.pop("latency_p95_flag_ms", None)
    if settings.get("jobs") == JobRetryRule().model_dump(mode="json"):
        settings.pop("jobs", None)
