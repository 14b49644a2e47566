"""The audit log and the canonical JSON and hashes every stored payload is compared by.

Idempotency (a resent step, label or answer is a duplicate, a different one a conflict)
rests on one canonical form: :func:`canonical_json` refuses NaN/Infinity so that a digest
always names one value.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    AuditEvent,
)
from lfd_study.study.errors import (
    InvalidInput,
)

SYSTEM = "system"

TOKEN_BYTES = 32  # 256-bit participant link tokens


def sha256_hex(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


def token_hash(token: str) -> str:
    return sha256_hex(token)


#: What ``json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)`` builds
#: on every call; kept, since every stored step's raw input goes through it.
_CANONICAL = json.JSONEncoder(sort_keys=True, separators=(",", ":"), allow_nan=False)


def canonical_json(value: Any) -> str:
    try:
        return _CANONICAL.encode(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"not JSON-serialisable without NaN/Infinity: {exc}") from exc


def audit(
    session: Session,
    actor: str,
    action: str,
    *,
    study_id: int | None = None,
    participant_id: int | None = None,
    **details: Any,
) -> None:
    """Append to the audit log (the only write path the log has)."""
    session.add(
        AuditEvent(
            actor=actor,
            action=action,
            study_id=study_id,
            participant_id=participant_id,
            details=json.loads(canonical_json(details)),
        )
    )
