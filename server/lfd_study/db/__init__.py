"""The study store: typed models, durable engines, Alembic migrations.

Reached through `lfd_study.study` and `lfd_study.analysis` (and the api's session
dependency); never imported by `sim` or `learning`.
"""

from lfd_study.db.engine import (
    DurabilityError,
    database_url,
    make_engine,
    make_session_factory,
    unit_of_work,
)
from lfd_study.db.models import Base

__all__ = [
    "Base",
    "DurabilityError",
    "database_url",
    "make_engine",
    "make_session_factory",
    "unit_of_work",
]
