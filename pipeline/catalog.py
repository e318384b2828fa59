"""``gait.duckdb``: one DuckDB view per derived table, over its Parquet files.

Views hold absolute paths to DERIVED/tables (and DERIVED/compacted, pipeline/compact.py), so
the database answers from any working directory. After DERIVED is moved or copied, ``gaitware catalog`` (or any run) rewrites the
views for the new place. Tables with no files yet are empty views with the contract's types.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import duckdb
import pyarrow.parquet as pq

from . import compact, schema, store

DB_NAME = "gait.duckdb"


def _quote_ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _quote_str(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def view_sql(derived: Path, table: str, files: list[Path]) -> str:
    """The view of a table over ``files`` (compact.compact's: per-capture files or compacted)."""
    cols = schema.duck_columns(table)
    root = derived / "tables" / table
    if not files:
        sel = ", ".join(f"CAST(NULL AS {t}) AS {_quote_ident(c)}" for c, t in cols)
        return f"CREATE VIEW {_quote_ident(table)} AS SELECT {sel} WHERE false"
    compacted = [f for f in files if root not in f.parents]
    # every file under the table's folder by one pattern; compacted partitions file by file
    source = (_quote_str((root / "**" / "*.parquet").as_posix()) if not compacted else
              "[" + ", ".join(_quote_str(f.as_posix()) for f in files) + "]")
    # files written before a column was added to the contract still answer, with NULL there
    present = set().union(*(pq.read_schema(f).names for f in files))
    sel = ", ".join(f"CAST({_quote_ident(c) if c in present else 'NULL'} AS {t}) AS {_quote_ident(c)}"
                    for c, t in cols)
    return (f"CREATE VIEW {_quote_ident(table)} AS SELECT {sel} FROM read_parquet({source}, "
            f"hive_partitioning = true, union_by_name = true)")


def build(derived: Path) -> bool:
    """(Re)write gait.duckdb when its view definitions changed. Returns True if written."""
    derived = Path(derived).resolve()
    statements = [view_sql(derived, t, compact.compact(derived, t)) for t in schema.contracts()]
    cols = [(t, c["name"], c["type"], c["unit"], c["description"])
            for t, spec in schema.contracts().items() for c in spec["columns"]]
    digest = hashlib.sha256("\n".join(statements + [repr(cols)]).encode()).hexdigest()
    db = derived / DB_NAME
    state = derived / "state" / "catalog.json"
    if db.exists() and (store.read_json(state) or {}).get("digest") == digest:
        return False
    tmp = derived / f".{DB_NAME}.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    con = duckdb.connect(str(tmp))
    try:
        for s in statements:
            con.execute(s)
        con.execute("CREATE TABLE gaitware_columns (table_name VARCHAR, column_name VARCHAR, type VARCHAR, "
                    "unit VARCHAR, description VARCHAR)")
        con.executemany("INSERT INTO gaitware_columns VALUES (?, ?, ?, ?, ?)", cols)
    finally:
        con.close()
    os.replace(tmp, db)
    store.write_json(state, {"digest": digest})
    return True


def connect(derived: Path) -> duckdb.DuckDBPyConnection:
    db = Path(derived) / DB_NAME
    if not db.exists():
        raise FileNotFoundError(f"{db} does not exist; run `gaitware ingest` (or `make all`) first")
    return duckdb.connect(str(db), read_only=True)
