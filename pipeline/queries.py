"""Named example queries (schema/queries/<name>.sql): what a lab asks of the database, runnable
as ``gaitware sql --query NAME``. Each file starts with comment lines saying what it answers."""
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
