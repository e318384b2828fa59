"""``gait.duckdb``: one DuckDB view per derived table, over its Parquet files.

Views name their files relative to DERIVED (``tables/<table>/**/*.parquet`` and the files of
DERIVED/compacted, pipeline/store/compact.py), so a DERIVED that is copied or moved queries its own
files: ``connect`` points DuckDB's file search path at the folder the database is in, and the
plain DuckDB CLI or Python opened from inside DERIVED finds them from its working directory.
``sandbox`` is the connection for what a user types: it reads DERIVED and nothing else
(docs/database.md).
Tables with no files yet are empty views with the contract's types.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import LIMITED_THREADS, store
from pipeline.io import timing
from pipeline.store import compact, schema

DB_NAME = "gait.duckdb"
LAYOUT = "relative"      # gaitware_catalog's paths: where the views' files are named from


def quote_ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _quote_str(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def view_sql(derived: Path, table: str, files: list[Path]) -> str:
    """The view of a table over ``files`` (compact.compact's: per-capture files or compacted)."""
    cols = schema.duck_columns(table)
    root = store.table_dir(derived, table)
    rel = lambda f: _quote_str(f.relative_to(derived).as_posix())  # noqa: E731
    if not files:
        sel = ", ".join(f"CAST(NULL AS {t}) AS {quote_ident(c)}" for c, t in cols)
        return f"CREATE VIEW {quote_ident(table)} AS SELECT {sel} WHERE false"
    compacted = [f for f in files if root not in f.parents]
    # every file under the table's folder by one pattern; compacted partitions file by file
    source = rel(root / "**" / "*.parquet") if not compacted else "[" + ", ".join(map(rel, files)) + "]"
    # files written before a column was added to the contract still answer, with NULL there
    present = _present(files, {c for c, _ in cols})
    sel = ", ".join(f"CAST({quote_ident(c) if c in present else 'NULL'} AS {t}) AS {quote_ident(c)}"
                    for c, t in cols)
    return (f"CREATE VIEW {quote_ident(table)} AS SELECT {sel} FROM read_parquet({source}, "
            f"hive_partitioning = true, union_by_name = true)")


def _present(files: list[Path], wanted: set) -> set:
    """The columns of ``wanted`` that at least one of ``files`` has: their schemas read until all
    are found (one file, as a rule: a build reads one footer a table, not one a file)."""
    present = set()
    for f in files:
        present |= wanted & set(pq.read_schema(f).names)
        if present == wanted:
            break
    return present


# views beside the tables': a renamed table under its old name (kept for one release), and the
# clinical angles in degrees, as people query them
EXTRA_VIEWS = {
    "h7_trajectories": "SELECT * FROM robot_trajectories",   # the name before issue 22: any robot is in it
    "joint_angles_deg": "SELECT *, degrees(angle_rad) AS angle_deg FROM joint_angles",
    "robot_trajectories_deg": "SELECT *, degrees(angle_rad) AS angle_deg, degrees(velocity_rad_s) AS velocity_deg_s "
                              "FROM robot_trajectories",
}


def extra_view_sql(temporary: bool = False) -> list[str]:
    """The CREATE statements of EXTRA_VIEWS (temporary: over a connection's own views of the tables)."""
    kind = "OR REPLACE TEMP VIEW" if temporary else "VIEW"
    return [f"CREATE {kind} {quote_ident(name)} AS {select}" for name, select in EXTRA_VIEWS.items()]


@timing.timed("catalog")
def build(derived: Path, force: bool = False) -> bool:
    """(Re)write gait.duckdb when its view definitions changed (or ``force``). Returns True if
    written."""
    derived = Path(derived).resolve()
    # the tables' compactions at once, on the cores Arrow may use: Arrow reads and writes Parquet
    # outside the GIL, and no worker of the run is at work now. A run with workers gave this
    # process one thread (pipeline.LIMITED_THREADS): it has every core back meanwhile;
    # threads a user limited stay limited
    arrow = pa.cpu_count()
    if os.environ.get(LIMITED_THREADS):
        pa.set_cpu_count(max(arrow, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                             else os.cpu_count() or 1))
    try:
        with ThreadPoolExecutor(min(pa.cpu_count(), 4)) as pool:
            files = dict(zip(schema.contracts(), pool.map(partial(compact.compact, derived), schema.contracts())))
    finally:
        pa.set_cpu_count(arrow)
    statements = [view_sql(derived, t, fs) for t, fs in files.items()] + extra_view_sql()
    cols = [(t, c["name"], c["type"], c["unit"], c["description"])
            for t, spec in schema.contracts().items() for c in spec["columns"]]
    digest = hashlib.sha256("\n".join(statements + [repr(cols)]).encode()).hexdigest()
    db = derived / DB_NAME
    state = derived / "state" / "catalog.json"
    if not force and db.exists() and (store.read_json(state) or {}).get("digest") == digest:
        return False
    tmp = derived / f".{DB_NAME}.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    con = duckdb.connect(str(tmp))
    try:
        # DuckDB binds a view when it is made: its relative files are looked up in DERIVED
        con.execute(f"SET file_search_path = {_quote_str(derived.as_posix())}")
        for s in statements:
            con.execute(s)
        # one Arrow table, not one INSERT a column: executemany costs a quarter of a second
        names = ("table_name", "column_name", "type", "unit", "description")
        con.register("columns_in", pa.table({n: pa.array([c[k] for c in cols], pa.string()) for k, n in enumerate(names)}))
        con.execute("CREATE TABLE gaitware_columns AS SELECT * FROM columns_in")
        con.unregister("columns_in")
        con.execute("CREATE TABLE gaitware_catalog AS SELECT 'paths' AS key, ? AS value", [LAYOUT])
    finally:
        con.close()
    os.chmod(tmp, store.file_mode())
    os.replace(tmp, db)
    store.write_json(state, {"digest": digest})
    return True


def _existing(derived: Path) -> Path:
    db = Path(derived).resolve() / DB_NAME
    if not db.exists():
        raise FileNotFoundError(f"{db} does not exist; run `gaitware ingest` (or `make all`) first")
    return db


def connect(derived: Path) -> duckdb.DuckDBPyConnection:
    """gait.duckdb, read-only, its views reading the files of the DERIVED it is in, from any
    working directory (DuckDB's file_search_path, a setting of this connection alone; where
    DERIVED's path holds a comma, which that list cannot, this session's own views)."""
    db = _existing(derived)
    con = duckdb.connect(str(db), read_only=True)
    here = db.parent.as_posix()
    if "," not in here:
        con.execute(f"SET file_search_path = {_quote_str(here)}")
        return con
    # the search path is a comma-separated list: name the files from here in views of this session
    for name, sql in con.execute("SELECT view_name, sql FROM duckdb_views() WHERE NOT internal AND "
                                 "database_name = current_database()").fetchall():
        for folder in ("tables/", compact.FOLDER + "/"):      # the start of each file's literal
            sql = sql.replace("'" + folder, _quote_str(f"{here}/{folder}")[:-1])
        con.execute(sql.replace("CREATE VIEW", "CREATE TEMP VIEW", 1))
    return con


@contextlib.contextmanager
def sandbox(derived: Path):
    """gait.duckdb for statements a user types (``gaitware sql``), while the block runs: the
    working directory is DERIVED, so relative names resolve there and nowhere else, and the
    database reads DERIVED only: no other file, no URL, no extension installed or loaded.
    DuckDB holds these for every connection of the process to this file, and does not open file
    access again once closed: this is for a process that answers the query (the CLI)."""
    db = _existing(derived)
    here = os.getcwd()
    os.chdir(db.parent)
    con = duckdb.connect(DB_NAME, read_only=True)
    try:
        if con.execute("SELECT current_setting('enable_external_access')").fetchone()[0]:
            for setting in (f"allowed_directories = [{_quote_str(db.parent.as_posix() + '/')}]",
                            "enable_external_access = false", "autoinstall_known_extensions = false",
                            "autoload_known_extensions = false"):
                con.execute(f"SET {setting}")
        yield con
    finally:
        con.close()
        os.chdir(here)


def relocatable(derived: Path) -> bool:
    """Whether gait.duckdb names its files relative to its folder (older catalogs held absolute
    paths, which read the folder they were made in after a copy)."""
    con = duckdb.connect(str(Path(derived) / DB_NAME), read_only=True)
    try:
        return con.execute("SELECT count(*) FROM duckdb_tables() WHERE table_name = 'gaitware_catalog'").fetchone()[0] \
            > 0 and con.execute("SELECT value FROM gaitware_catalog WHERE key = 'paths'").fetchone()[0] == LAYOUT
    finally:
        con.close()
