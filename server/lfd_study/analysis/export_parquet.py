"""Typed Parquet tables: the data dictionary's types, kept through pandas and Arrow.

A CSV loses types (a nullable integer comes back as float, a version string "1" as an
integer); Parquet keeps them. Each logical type has one Arrow type: integers int64
(nullable, read by pandas as ``Int64`` with ``types_mapper``/``dtype_backend``), numbers
float64, booleans bool, timestamps microsecond UTC, strings utf8, JSON cells canonical
JSON text (documented as such). Rows are streamed in record batches, so a large study is
never held in memory, and the file is written atomically.
"""

from __future__ import annotations

import datetime as dt
import enum
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from lfd_study.analysis.atomic import atomic_path
from lfd_study.analysis.data_dictionary import ColumnDoc
from lfd_study.analysis.export_snapshot import PacedFile

BATCH_ROWS = 5000

ARROW_TYPES: dict[str, pa.DataType] = {
    "integer": pa.int64(),
    "number": pa.float64(),
    "boolean": pa.bool_(),
    "string": pa.string(),
    "json": pa.string(),
    "datetime": pa.timestamp("us", tz="UTC"),
}


def arrow_schema(docs: Sequence[ColumnDoc]) -> pa.Schema:
    """The Arrow schema of one table, each field carrying its description as metadata."""
    fields = []
    for d in docs:
        meta = {"description": d.description}
        if d.unit:
            meta["unit"] = d.unit
        fields.append(pa.field(d.column, ARROW_TYPES[d.type], nullable=True, metadata=meta))
    return pa.schema(fields)


def _cell(value: Any, kind: str) -> Any:
    if value is None:
        return None
    if isinstance(value, enum.Enum):
        value = value.value
    if kind == "json":
        return value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    if kind == "datetime" and isinstance(value, dt.datetime) and value.tzinfo is None:
        return value.replace(tzinfo=dt.UTC)
    if kind == "boolean":
        return bool(value)
    if kind == "string" and not isinstance(value, str):
        return str(value)
    return value


def write_parquet(path: Path, docs: Sequence[ColumnDoc], rows: Iterator[dict[str, Any]]) -> None:
    """Write one table to `path` (atomically), streaming `rows` in batches."""
    schema = arrow_schema(docs)
    kinds = [(d.column, d.type) for d in docs]
    with (
        atomic_path(path) as tmp,
        open(tmp, "wb") as raw,
        pq.ParquetWriter(PacedFile(raw), schema, compression="zstd") as writer,
    ):
        batch: list[dict[str, Any]] = []
        for record in rows:
            batch.append({c: _cell(record.get(c), k) for c, k in kinds})
            if len(batch) >= BATCH_ROWS:
                writer.write_batch(pa.RecordBatch.from_pylist(batch, schema=schema))
                batch = []
        if batch:
            writer.write_batch(pa.RecordBatch.from_pylist(batch, schema=schema))


def read_parquet_frame(path: Path) -> Any:
    """A table as pandas with the dictionary's dtypes (nullable Int64, boolean, string)."""
    import pandas as pd

    mapping = {
        pa.int64(): pd.Int64Dtype(),
        pa.bool_(): pd.BooleanDtype(),
        pa.string(): pd.StringDtype(),
    }
    return pq.read_table(path).to_pandas(types_mapper=mapping.get)
