"""Each study's frozen protocol, parsed once per process, and the phase plan of each order.

Every participant-facing call needs the participant's plan (their counterbalanced block
order applied to the protocol); parsing the snapshot each time would cost more than the
call itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from lfd_study.db.models import (
    Study,
)
from lfd_study.study.protocol import (
    PlannedPhase,
    Protocol,
    protocol_from_snapshot,
)


@dataclass
class _ParsedProtocol:
    """A study's protocol parsed once, with the phase plan of every block order asked for."""

    protocol: Protocol
    plans: dict[tuple[str, ...], tuple[PlannedPhase, ...]] = field(default_factory=dict)

    def plan(self, order: tuple[str, ...]) -> tuple[PlannedPhase, ...]:
        plan = self.plans.get(order)
        if plan is None:
            plan = self.plans[order] = tuple(self.protocol.plan(order))
        return plan


#: Parsed protocols by the SHA-256 of their canonical snapshot. The snapshot of a study is
#: written once, with its hash, so the hash alone names it; without this, every step batch
#: re-serialised the whole snapshot just to look its parse up (on the database thread,
#: competing with live sockets for the interpreter).
_PARSED_BY_SHA: dict[str, _ParsedProtocol] = {}
_MAX_CACHED_PROTOCOLS = 64


def _parsed(study: Study) -> _ParsedProtocol:
    parsed = _PARSED_BY_SHA.get(study.protocol_sha256)
    if parsed is None:
        parsed = _ParsedProtocol(protocol_from_snapshot(study.protocol_snapshot))
        if parsed.protocol.sha256() != study.protocol_sha256:
            # A snapshot that does not match its hash is served, never cached by it.
            return parsed
        if len(_PARSED_BY_SHA) >= _MAX_CACHED_PROTOCOLS:
            _PARSED_BY_SHA.pop(next(iter(_PARSED_BY_SHA)))
        _PARSED_BY_SHA[study.protocol_sha256] = parsed
    return parsed


def parsed_protocol_by_sha(protocol_sha256: str) -> Protocol | None:
    """The protocol with this hash if this process has parsed it (and it matched its hash),
    else None: a caller that read only the hash loads the study on a miss."""
    parsed = _PARSED_BY_SHA.get(protocol_sha256)
    return None if parsed is None else parsed.protocol


def study_protocol(study: Study) -> Protocol:
    """The study's protocol, parsed once per process (checked against its stored hash)."""
    return _parsed(study).protocol


def study_plan(study: Study, order: Sequence[str]) -> tuple[PlannedPhase, ...]:
    """The phases a participant with block order `order` goes through (cached)."""
    return _parsed(study).plan(tuple(order))
