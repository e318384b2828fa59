"""Named example queries (schema/queries/<name>.sql): what a lab asks of the database, runnable
as ``gaitware sql --query NAME``. Each file starts with comment lines saying what it answers.
They read ``captures`` as the plausible captures only (plausible_only) unless asked otherwise."""
from __future__ import annotations

from pathlib import Path

QUERIES = Path(__file__).resolve().parents[1] / "schema" / "queries"


def names() -> list[str]:
    return sorted(p.stem for p in QUERIES.glob("*.sql"))


def text(name: str) -> str:
    p = QUERIES / f"{name}.sql"
    if not p.exists():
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
    """Make ``captures`` on this connection the captures no stage calls implausible or failed
    (pipeline.quality), for the queries run on it after; the database is not changed."""
    db = con.execute("SELECT current_database()").fetchone()[0]
    q = '"' + db.replace('"', '""') + '"'
    con.execute(f"CREATE OR REPLACE TEMP VIEW captures AS SELECT * FROM {q}.main.captures WHERE capture_id NOT IN "
                f"(SELECT capture_id FROM {q}.main.capture_quality WHERE status IN ('implausible', 'failed'))")
