"""Every column of every export has a description, a type and (where it applies) a unit.

When this fails it names the column and the file to edit: a new column on an exported table
needs an entry in ``server/lfd_study/analysis/data_dictionary.yaml`` (or ``private:`` with
the reason it must never leave the store).
"""

from __future__ import annotations

import pytest
from sqlalchemy import Column, Integer, MetaData, Table

from lfd_study.analysis import data_dictionary as dd
from lfd_study.analysis.export import RESULTS_COLUMNS, TABLES, table_columns
from lfd_study.analysis.export_lerobot import features as lerobot_features
from lfd_study.sim.config import WorldConfig


def _exported() -> list[tuple[str, list[str], object]]:
    n = WorldConfig().n_objects
    tables: list[tuple[str, list[str], object]] = [
        (t.name, table_columns(t, n), t.model) for t in TABLES
    ]
    tables.append(("results", list(RESULTS_COLUMNS), None))
    tables.append(("lerobot_frames", list(lerobot_features(WorldConfig(), color=True)), None))
    return tables


def test_every_exported_column_has_a_description() -> None:
    problems = [p for name, cols, model in _exported() for p in dd.undocumented(name, cols, model)]
    assert not problems, "\n".join(problems)


def test_every_documented_column_has_a_type_the_readers_know() -> None:
    for name, cols, model in _exported():
        for doc in dd.document(name, cols, model):
            assert doc.type in dd.LOGICAL_TYPES
            assert doc.description
            assert doc.pandas_dtype


def test_a_new_undocumented_column_is_named_with_where_to_document_it() -> None:
    table = Table(
        "steps_probe",
        MetaData(),
        Column("id", Integer, primary_key=True),
        Column("t", Integer),
        Column("intervention_latency_ms", Integer),
    )

    class Probe:
        __table__ = table
        __name__ = "Probe"

    problems = dd.undocumented("steps", ["id", "t", "intervention_latency_ms"], Probe)
    assert len(problems) == 1
    assert "steps.intervention_latency_ms has no entry" in problems[0]
    assert dd.DICTIONARY_HINT in problems[0]
    with pytest.raises(dd.UndocumentedColumnError, match=r"steps\.intervention_latency_ms"):
        dd.document("steps", ["id", "t", "intervention_latency_ms"], Probe)
    # withheld from the flat exports until documented
    assert "intervention_latency_ms" not in dd.exported_columns("steps", Probe)


def test_private_columns_are_never_exported() -> None:
    for t in TABLES:
        hidden = dd.private_columns(t.name, t.model)
        assert not hidden & set(table_columns(t, 4)), t.name
    assert "token_sha256" in dd.private_columns("participants", TABLES[1].model)
