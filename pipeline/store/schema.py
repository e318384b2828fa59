"""Table contracts from ``schema/tables.toml``: typed empty frames, casting, README rendering."""
from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.io import resources

_ARROW = {"string": pa.string(), "int32": pa.int32(), "int64": pa.int64(), "float64": pa.float64(),
          "bool": pa.bool_()}
_DUCK = {"string": "VARCHAR", "int32": "INTEGER", "int64": "BIGINT", "float64": "DOUBLE", "bool": "BOOLEAN"}


@functools.cache
def contracts() -> dict:
    raw = resources.schema_toml("tables.toml")
    out = {}
    for name, t in raw.items():
        cols = [dict(zip(("name", "type", "unit", "description"), c)) for c in t["columns"]]
        out[name] = {**t, "columns": cols}
    return out


def arrow_schema(table: str) -> pa.Schema:
    return pa.schema([(c["name"], _ARROW[c["type"]]) for c in contracts()[table]["columns"]])


def duck_columns(table: str) -> list[tuple[str, str]]:
    return [(c["name"], _DUCK[c["type"]]) for c in contracts()[table]["columns"]]


def to_arrow(table: str, df: pd.DataFrame) -> pa.Table:
    """The frame as an Arrow table in contract order and types; missing columns are null.
    Extra columns are an error: every column must be documented."""
    schema = arrow_schema(table)
    extra = set(df.columns) - set(schema.names)
    if extra:
        raise KeyError(f"{table}: columns not in schema/tables.toml: {sorted(extra)}")
    arrays = []
    n = len(df)
    for field in schema:
        if field.name in df.columns:
            col = df[field.name]
            if pa.types.is_string(field.type):
                if pd.api.types.infer_dtype(col, skipna=True) in ("string", "empty"):
                    # strings and nulls only: Arrow converts them in C (a Python loop costs 2.6 us a row)
                    arrays.append(pa.array(col, type=field.type, from_pandas=True))
                else:
                    vals = [None if (v is None or (isinstance(v, float) and np.isnan(v))) else str(v) for v in col]
                    arrays.append(pa.array(vals, type=field.type))
            elif pa.types.is_integer(field.type):
                arrays.append(pa.array(col.astype("Int64" if col.isna().any() else np.int64), type=field.type,
                                       from_pandas=True))
            else:
                # NaN is written as null: SQL aggregates skip it instead of turning NaN
                arrays.append(pa.array(np.asarray(col, dtype=float) if pa.types.is_floating(field.type) else col,
                                       type=field.type, from_pandas=True))
        else:
            arrays.append(pa.nulls(n, type=field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def markdown() -> str:
    """The table list for the README."""
    lines = []
    for name, t in contracts().items():
        lines.append(f"#### `{name}` ({t['stage']})\n\n{t['description']} Keys: "
                     + ", ".join(f"`{k}`" for k in t["keys"]) + ".\n")
        lines.append("| column | type | unit | meaning |\n|---|---|---|---|")
        for c in t["columns"]:
            meaning = c["description"].replace("|", "\\|")     # a | inside a cell ends it in Markdown
            lines.append(f"| `{c['name']}` | {c['type']} | {c['unit']} | {meaning} |")
        lines.append("")
    return "\n".join(lines)
