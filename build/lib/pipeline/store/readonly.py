"""Which SQL only reads: the check ``gaitware sql`` makes before it runs a text.

DuckDB's own parser says what each statement is (``extract_statements``); a SELECT's parse tree
(``json_serialize_sql``) names every function it calls, and a table function that changes
DuckDB's state or writes files (``enable_profiling``, ``enable_logging``, ``checkpoint``, ...)
is refused by name, as is ``query()``, which would hide a statement in a string. The
connection it runs on reads DERIVED alone (pipeline.store.catalog.sandbox): this check keeps a
statement from writing there.
"""
from __future__ import annotations

import functools
import json

import duckdb

READING = "SELECT, WITH, FROM, VALUES, DESCRIBE, SHOW, SUMMARIZE, EXPLAIN and read-only PRAGMAs"
# the PRAGMAs that only tell (a PRAGMA that sets is parsed as SET, and refused as one)
READ_PRAGMAS = {"table_info", "show", "show_tables", "show_tables_expanded", "show_databases", "database_list",
                "database_size", "storage_info", "version", "platform", "functions", "collations",
                "metadata_info", "user_agent"}
# table functions that read; the rest of DuckDB's table functions change its state or run text
READ_TABLE_FUNCTIONS = {"range", "generate_series", "unnest", "repeat", "repeat_row", "glob", "summary",
                        "sniff_csv", "query_table", "json_each", "json_tree", "histogram", "histogram_values",
                        "test_all_types", "test_vector_types", "icu_calendar_names", "pg_timezone_names",
                        "which_secret", "seq_scan"}
READ_TABLE_PREFIXES = ("read_", "parquet_", "duckdb_", "pragma_")
# scalar functions with effects beyond their result
EFFECT_FUNCTIONS = {"write_log", "nextval", "setval", "sleep_ms", "pg_sleep"}


class RefusedStatement(ValueError):
    pass


def _refuse(where: str, what: str) -> RefusedStatement:
    return RefusedStatement(f"refused: {where} {what}; gaitware sql only reads ({READING}). To save a result: "
                            "--format csv|json|parquet --out FILE")


@functools.cache
def _table_functions() -> frozenset:
    """DuckDB's table functions, by name (the built-in ones: read once per process)."""
    con = duckdb.connect()
    try:
        return frozenset(r[0] for r in con.execute("SELECT DISTINCT function_name FROM duckdb_functions() "
                                                   "WHERE function_type = 'table'").fetchall())
    finally:
        con.close()


def _called(tree) -> set:
    """Every function name a serialized parse tree calls."""
    if isinstance(tree, dict):
        own = {tree["function_name"]} if isinstance(tree.get("function_name"), str) else set()
        return own.union(*map(_called, tree.values()))
    if isinstance(tree, list):
        return set().union(*map(_called, tree))
    return set()


def _check_select(con, sql: str, where: str) -> None:
    try:
        tree = json.loads(con.execute("SELECT json_serialize_sql(?)", [sql]).fetchone()[0])
        called = _called(tree)
    except RecursionError:
        raise _refuse(where, "is nested too deeply to be checked") from None
    if tree.get("error"):
        raise _refuse(where, f"cannot be checked ({tree.get('error_message', 'not a plain SELECT')})")
    tables = _table_functions()
    for name in sorted(called):
        if name in EFFECT_FUNCTIONS or (name in tables and name not in READ_TABLE_FUNCTIONS
                                        and not name.startswith(READ_TABLE_PREFIXES)):
            raise _refuse(where, f"calls {name}(), which changes DuckDB's state, writes or runs a text")


def _words(sql: str) -> list[tuple[int, str]]:
    """(byte offset, text) of each token but comments, by DuckDB's tokenizer (whose offsets
    count UTF-8 bytes, not characters)."""
    raw = sql.encode()
    tokens = [pos for pos, kind in duckdb.tokenize(sql) if kind != duckdb.token_type.comment]
    return [(pos, raw[pos:].split(None, 1)[0].decode(errors="replace")) for pos in tokens]


def _explained(sql: str, where: str) -> str:
    """The statement an EXPLAIN explains; EXPLAIN ANALYZE (and the option list, where ANALYZE
    can hide) runs it, so is refused."""
    words = _words(sql)
    if len(words) < 2 or words[1][1].upper().startswith(("ANALYZE", "(")):
        raise _refuse(where, "is EXPLAIN ANALYZE or EXPLAIN with options, which run what they explain: use EXPLAIN "
                      "alone")
    return sql.encode()[words[1][0]:].decode()


def check_reads(sql: str) -> None:
    """Refuse, before anything runs, a text holding any statement that does not only read;
    RefusedStatement names the first and why."""
    try:
        statements = duckdb.extract_statements(sql)
    except (TypeError, UnicodeError):                 # DuckDB's binding refuses text that is not UTF-8
        raise RefusedStatement("the SQL is not UTF-8 text") from None
    except duckdb.Error as exc:
        raise RefusedStatement(f"the SQL does not parse: {str(exc).splitlines()[0]}") from None
    con = duckdb.connect()
    try:
        for i, st in enumerate(statements, start=1):
            where = f"statement {i} ({' '.join(st.query.split())[:60]!r})" if len(statements) > 1 else "the statement"
            try:
                kind = st.type.name
            except ValueError:              # a statement type this duckdb's Python enum does not know
                raise _refuse(where, "is of a kind gaitware does not know") from None
            if kind == "EXPLAIN":
                check_reads(_explained(st.query, where))
            elif kind == "PRAGMA":
                words = _words(st.query)
                name = words[1][1].split("(")[0].split("=")[0].lower() if len(words) > 1 else ""
                if name not in READ_PRAGMAS:
                    raise _refuse(where, f"is PRAGMA {name}")
            elif kind == "SELECT":
                _check_select(con, st.query, where)
            elif kind == "MULTI":
                raise _refuse(where, "makes types before it reads (a PIVOT without its values: list them, "
                              "PIVOT t ON col IN ('a', 'b') USING ...)")
            else:
                raise _refuse(where, f"is {kind}")
    finally:
        con.close()
