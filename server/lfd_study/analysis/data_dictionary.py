"""The data dictionary: every exported column's type, unit, allowed values and derivation.

The descriptions live in ``data_dictionary.yaml`` beside this module (text a person edits,
kept apart from the code that reads it); the types of stored columns come from the
database models, so they cannot drift from the schema. Every export writes the same
dictionary (``data_dictionary.csv``) and a Frictionless ``datapackage.json`` from it, the
Parquet writer takes its Arrow types from it and the tests read the files back with the
pandas dtypes it states.

A column without an entry is an error, not an empty cell: :func:`document` raises
:class:`UndocumentedColumnError` naming the table, the column and the file to edit, and a
column the YAML marks ``private`` is never exported. That makes a new column on an
exported table (or a new exported table) a decision its author has to write down.
"""

from __future__ import annotations

import enum
import functools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from sqlalchemy import JSON, Boolean, DateTime, Float, Integer, TypeDecorator
from sqlalchemy import Enum as SAEnum

DICTIONARY_FILE = Path(__file__).with_name("data_dictionary.yaml")
DICTIONARY_HINT = "server/lfd_study/analysis/data_dictionary.yaml"

#: The logical types of the dictionary and how each reader should take them.
LOGICAL_TYPES = ("integer", "number", "boolean", "string", "datetime", "json", "array", "image")
PANDAS_DTYPES = {
    "integer": "Int64",
    "number": "float64",
    "boolean": "boolean",
    "string": "string",
    "json": "string",
    "datetime": "datetime64[us, UTC]",
    "array": "object",
    "image": "object",
}
FRICTIONLESS_TYPES = {
    "integer": "integer",
    "number": "number",
    "boolean": "boolean",
    "string": "string",
    "json": "any",
    "datetime": "datetime",
    "array": "array",
    "image": "object",
}


class UndocumentedColumnError(ValueError):
    """An exported column has no entry (or an empty description) in the dictionary."""


@dataclass(frozen=True)
class ColumnDoc:
    """One column of one exported table, as the dictionary files state it."""

    table: str
    column: str
    type: str
    description: str
    unit: str = ""
    allowed: str = ""
    derived: str = ""
    nullable: bool = True

    @property
    def pandas_dtype(self) -> str:
        return PANDAS_DTYPES[self.type]


@functools.cache
def _tables() -> dict[str, Any]:
    with DICTIONARY_FILE.open(encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    tables: dict[str, Any] = data["tables"]
    return tables


def table_names() -> list[str]:
    """Every table the dictionary documents."""
    return list(_tables())


def table_description(table: str) -> str:
    entry = _tables().get(table)
    return "" if entry is None else str(entry.get("description", "")).strip()


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(re.escape(name).replace(re.escape("{i}"), r"\d+") + r"\Z")


def _entry(table: str, column: str) -> dict[str, Any] | None:
    columns: dict[str, Any] = (_tables().get(table) or {}).get("columns") or {}
    if column in columns:
        return dict(columns[column] or {})
    for name, entry in columns.items():
        if "{i}" in name and _pattern(name).match(column):
            return dict(entry or {})
        if name.endswith("*") and column.startswith(name[:-1]):
            return dict(entry or {})
    return None


def private_columns(table: str, model: Any) -> set[str]:
    """The model's columns of `table` that the dictionary marks private (never exported)."""
    names = {c.name for c in model.__table__.columns}
    return {n for n in names if (_entry(table, n) or {}).get("private")}


def exported_columns(table: str, model: Any) -> list[str]:
    """The model's columns the flat tables carry, in schema order: less the private ones,
    those exported under another name, and those the dictionary does not know (an unknown
    column is withheld until documented; the dictionary test names it)."""
    shown = []
    for col in model.__table__.columns:
        entry = _entry(table, col.name)
        if entry is not None and not entry.get("private") and not entry.get("renamed"):
            shown.append(col.name)
    return shown


def logical_type(column: Any) -> str:
    """The dictionary type of a SQLAlchemy column (the models' types, not a copy of them)."""
    kind = column.type
    if isinstance(kind, SAEnum):
        return "string"
    if isinstance(kind, Boolean):
        return "boolean"
    if isinstance(kind, Integer):
        return "integer"
    if isinstance(kind, Float):
        return "number"
    if isinstance(kind, JSON):
        return "json"
    if isinstance(kind, DateTime) or (
        isinstance(kind, TypeDecorator) and isinstance(kind.impl_instance, DateTime)
    ):
        return "datetime"
    return "string"


def _enum_values(column: Any) -> str:
    kind = column.type
    if isinstance(kind, SAEnum) and kind.enum_class is not None:
        members: list[enum.Enum] = list(kind.enum_class)
        return ", ".join(str(m.value) for m in members)
    return ""


def _missing(table: str, column: str, entry: dict[str, Any] | None) -> str | None:
    if entry is not None and entry.get("private"):
        return f"{table}.{column} is marked private in {DICTIONARY_HINT} but is exported"
    if entry is None or not str(entry.get("description", "")).strip():
        what = "has no entry" if entry is None else "has an empty description"
        return (
            f"{table}.{column} {what}: add `{column}: {{description: ...}}` under "
            f"`tables: {table}: columns:` in {DICTIONARY_HINT} (unit, allowed and derived "
            "where they apply; `private: <reason>` instead if it must never be exported)"
        )
    return None


def undocumented(table: str, columns: Sequence[str], model: Any | None = None) -> list[str]:
    """One message per exported column of `table` lacking a description (empty: complete).

    With `model`, every model column must have an entry too (documented or private), so
    that a new stored column cannot reach the SQLite copy unexamined.
    """
    problems = [p for c in columns if (p := _missing(table, c, _entry(table, c)))]
    if table not in _tables():
        problems.insert(
            0, f"table {table!r} is exported but has no `{table}:` in {DICTIONARY_HINT}"
        )
    elif not table_description(table):
        problems.insert(0, f"table {table!r} has no description in {DICTIONARY_HINT}")
    if model is not None:
        listed = set(columns)
        for col in model.__table__.columns:
            if col.name not in listed and _entry(table, col.name) is None:
                problems.append(
                    f"{table}.{col.name} (a column of the {model.__name__} model) has no "
                    f"entry: document it under `tables: {table}: columns:` in "
                    f"{DICTIONARY_HINT}, or mark it `private: <reason>`"
                )
    return problems


def document(
    table: str,
    columns: Sequence[str],
    model: Any | None = None,
    types: Mapping[str, str] | None = None,
) -> list[ColumnDoc]:
    """The dictionary's entries for `columns` of `table`, in order.

    Types: the YAML's ``type`` when it states one, else the model column's, else `types`.
    Raises :class:`UndocumentedColumnError` listing every column that lacks a description.
    """
    problems = undocumented(table, columns, model)
    if problems:
        raise UndocumentedColumnError("; ".join(problems))
    model_columns = {} if model is None else {c.name: c for c in model.__table__.columns}
    docs = []
    for name in columns:
        entry = _entry(table, name) or {}
        col = model_columns.get(name)
        # the YAML's type wins (e.g. JSON kept in a Text column), then the model's
        kind = entry.get("type") or (
            logical_type(col) if col is not None else (types or {}).get(name)
        )
        if kind not in LOGICAL_TYPES:
            raise UndocumentedColumnError(
                f"{table}.{name} needs `type:` (one of {', '.join(LOGICAL_TYPES)}) in "
                f"{DICTIONARY_HINT}"
            )
        allowed = str(entry.get("allowed", "")) or (_enum_values(col) if col is not None else "")
        docs.append(
            ColumnDoc(
                table=table,
                column=name,
                type=str(kind),
                description=str(entry["description"]).strip(),
                unit=str(entry.get("unit", "")),
                allowed=allowed,
                derived=str(entry.get("derived", "")) or ("stored" if col is not None else ""),
                nullable=True if col is None else bool(col.nullable),
            )
        )
    return docs


DICTIONARY_HEADER = (
    "table", "column", "type", "pandas_dtype", "unit", "allowed", "derived", "nullable",
    "description",
)  # fmt: skip


def dictionary_rows(docs: Sequence[ColumnDoc]) -> list[dict[str, Any]]:
    """Rows of ``data_dictionary.csv``."""
    return [
        {
            "table": d.table,
            "column": d.column,
            "type": d.type,
            "pandas_dtype": d.pandas_dtype,
            "unit": d.unit,
            "allowed": d.allowed,
            "derived": d.derived,
            "nullable": d.nullable,
            "description": d.description,
        }
        for d in docs
    ]


def frictionless_field(doc: ColumnDoc) -> dict[str, Any]:
    """A Frictionless Table Schema field for one CSV column."""
    field: dict[str, Any] = {
        "name": doc.column,
        "type": FRICTIONLESS_TYPES[doc.type],
        "description": doc.description,
    }
    if doc.type == "boolean":
        field["trueValues"] = ["1"]
        field["falseValues"] = ["0"]
    if doc.unit:
        field["unit"] = doc.unit
    if doc.allowed:
        field["allowed"] = doc.allowed
    if doc.derived and doc.derived != "stored":
        field["derived"] = doc.derived
    if not doc.nullable and doc.type in ("integer", "number", "boolean", "datetime"):
        field["constraints"] = {"required": True}
    return field
