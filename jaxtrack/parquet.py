"""Records as Parquet files: the CSV's columns, each a numeric column of its own, and the
record's metadata (the sidecar's fields) in the file's key-value metadata.

A long record is millions of rows (a 2 kHz accelerometer over an hour); as CSV text that
is some 40 bytes a sample, parsed cell by cell. Parquet stores each column as binary
numbers, compressed, and reads them whole. The columns and the checks are the CSV's
(``record.read_record``): a missing column, a null or non-finite cell, a column that
does not hold numbers raise ``ValueError`` naming them; rows are counted from 1. The
metadata, where the file states it, is a JSON object with a sidecar's fields under the
key ``METADATA_KEY``, read as a CSV's header block is (``metadata.read_header_block``).

pyarrow reads and writes the files; it is an optional dependency
(``pip install 'jaxtrack[parquet]'``), asked for only when a Parquet file is used.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from ._types import PathLike

__all__ = ["SUFFIXES", "METADATA_KEY", "is_parquet", "column_names", "read_numeric",
           "file_metadata", "write_columns"]

SUFFIXES = (".parquet", ".pq")
METADATA_KEY = b"jaxtrack.metadata"


def is_parquet(path: PathLike) -> bool:
    """Whether ``path`` names a Parquet file (by its suffix)."""
    return pathlib.Path(path).suffix.lower() in SUFFIXES


def _pyarrow(path):
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise ValueError(f"{pathlib.Path(path).name} is a Parquet file, which needs pyarrow: "
                         "pip install 'jaxtrack[parquet]' (or pip install pyarrow)") from None
    return pyarrow


def _schema(path, what):
    pa = _pyarrow(path)
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"{what} file {str(path)!r} does not exist")
    try:
        return pa, pa.parquet.read_schema(path)
    except (pa.ArrowException, OSError) as err:
        raise ValueError(f"{path.name} is not a readable Parquet file: {err}") from None


def column_names(path: PathLike, what: str) -> list[str]:
    """The columns of a Parquet file, in its order (``what`` names the file in errors)."""
    return list(_schema(path, what)[1].names)


def read_numeric(path: PathLike, names: list[str]) -> dict[str, np.ndarray]:
    """The columns ``names`` of a Parquet file as float64 arrays, checked: each holds numbers,
    has no null cell and no non-finite one (rows counted from 1: the file has no header
    row), and there is at least one row."""
    pa, schema = _schema(path, "record")
    source = pathlib.Path(path).name
    for c in names:
        kind = schema.field(c).type
        if not (pa.types.is_floating(kind) or pa.types.is_integer(kind)):
            raise ValueError(f"{source}: column {c} holds {kind}, not numbers")
    try:
        table = pa.parquet.read_table(path, columns=names)
    except (pa.ArrowException, OSError) as err:
        raise ValueError(f"{source} is not a readable Parquet file: {err}") from None
    if table.num_rows == 0:
        raise ValueError(f"{source} has no rows")
    cols = {}
    for c in names:
        column = table.column(c)
        if column.null_count:
            row = int(np.flatnonzero(np.asarray(column.is_null()))[0]) + 1
            raise ValueError(f"{source}: row {row}, column {c} is empty (null)")
        values = column.to_numpy().astype(float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            row = int(bad[0])
            raise ValueError(f"{source}: row {row + 1}, column {c} must be finite; got "
                             f"{float(values[row])!r}")
        cols[c] = values
    return cols


def file_metadata(path: PathLike) -> dict | None:
    """The JSON object a Parquet record states under ``METADATA_KEY``; None if it states none."""
    _, schema = _schema(path, "record")
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        return None
    source = f"{pathlib.Path(path).name} (file metadata {METADATA_KEY.decode()})"
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{source} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold one JSON object")
    return data


def write_columns(path: PathLike, columns: dict[str, np.ndarray],
                  metadata: dict | None = None) -> None:
    """Write ``columns`` (name -> 1-D array, float64) as a Parquet file, with ``metadata``
    (a JSON-able object) under ``METADATA_KEY`` where given."""
    pa = _pyarrow(path)
    table = pa.table({name: np.asarray(v, dtype=float) for name, v in columns.items()})
    if metadata is not None:
        table = table.replace_schema_metadata({METADATA_KEY: json.dumps(metadata)})
    pa.parquet.write_table(table, path)
