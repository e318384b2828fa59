"""Named example queries (schema/queries/<name>.sql): what a lab asks of the database, runnable
as ``gaitware sql --query NAME``. Each file starts with comment lines saying what it answers.
They read the plausible captures only (plausible_only) unless asked otherwise."""
from __future__ import annotations

from pathlib import Path

QUERIES = Path(__file__).resolve().parents[1] / "schema" / "queries"


def names() -> list[str]:
    return sorted(p.stem for p in QUERIES.glob("*.sql"))


def text(name: str) -> str:
    p = QUERIES / f"{name}.sql"
    if name not in names():
        raise ValueError(f"no query {name!r}; the named queries are: {', '.join(names())}")
    return p.read_text()


def description(name: str) -> str:
    """The query's leading comment, as one paragraph."""
    lines = []
    for line in text(name).splitlines():
        if not line.startswith("--"):
            break
        lines.append(line[2:].strip())
    return " ".join(lines)


def plausible_only(con) -> None:
    """Make every table on this connection hold only the captures no stage calls implausible or
    failed (pipeline.quality), and only the walks made of them (a captured walk's walk_id is its
    capture_id), for the queries run on it after; the database is not changed."""
    from . import schema
    db = con.execute("SELECT current_database()").fetchone()[0]
    q = '"' + db.replace('"', '""') + '"'
    con.execute(f"CREATE OR REPLACE TEMP TABLE gaitware_left_out AS SELECT DISTINCT capture_id AS id FROM "
                f"{q}.main.capture_quality WHERE status IN ('implausible', 'failed')")
    for name, t in schema.contracts().items():
        cols = {c["name"] for c in t["columns"]}
        key = "capture_id" if "capture_id" in cols else "walk_id" if "walk_id" in cols else None
        if key and name != "capture_quality":
            con.execute(f'CREATE OR REPLACE TEMP VIEW "{name}" AS SELECT * FROM {q}.main."{name}" '
                        f"WHERE {key} NOT IN (SELECT id FROM gaitware_left_out)")

