"""Named example queries (schema/queries/<name>.sql): what a lab asks of the database, runnable
as ``gaitware sql --query NAME``. Each file starts with comment lines saying what it answers.
They read the plausible captures only (plausible_only) unless asked otherwise."""
from __future__ import annotations

from pipeline.io import resources

QUERIES = resources.schema_path("queries")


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
    """Make every table on this connection hold only the captures none of their own stages calls
    implausible or failed (pipeline.store.quality.STAGES), and only the walks made of them (a captured
    walk's walk_id is its capture_id); a robot's tables (stage retarget) also leave out the
    retargets called implausible. For the queries run on it after; the database is not changed."""
    from pipeline.store import catalog, quality, schema
    db = con.execute("SELECT current_database()").fetchone()[0]
    q = catalog.quote_ident(db)
    # a capture's own tables answer for its own stages; a robot's tables for the retarget too
    for left_out, names in (("gaitware_left_out", quality.STAGES),
                            ("gaitware_left_out_robot", quality.STAGES + quality.ROBOT_STAGES)):
        con.execute(f"CREATE OR REPLACE TEMP TABLE {left_out} AS SELECT DISTINCT capture_id AS id FROM "
                    f"{q}.main.capture_quality WHERE status IN ('implausible', 'failed') AND stage IN ({quality.stage_list(names)})")
    for name, t in schema.contracts().items():
        cols = {c["name"] for c in t["columns"]}
        key = "capture_id" if "capture_id" in cols else "walk_id" if "walk_id" in cols else None
        left_out = "gaitware_left_out_robot" if t.get("stage") in quality.ROBOT_STAGES else "gaitware_left_out"
        if key and name != "capture_quality":
            con.execute(f'CREATE OR REPLACE TEMP VIEW "{name}" AS SELECT * FROM {q}.main."{name}" '
                        f"WHERE {key} NOT IN (SELECT id FROM {left_out})")
    for statement in catalog.extra_view_sql(temporary=True):   # over the views above, not the database's
        con.execute(statement)

