"""Contracts (schema/tables.toml) against what is written; the command line."""
import subprocess
import sys

import pyarrow.parquet as pq
from conftest import ROOT

from pipeline.store import schema


def test_every_written_table_matches_its_contract(sample_db):
    derived, _ = sample_db
    seen = set()
    for name in schema.contracts():
        files = list((derived / "tables" / name).rglob("*.parquet"))
        for f in files:
            assert pq.read_schema(f).remove_metadata().equals(schema.arrow_schema(name)), f
        if files:
            seen.add(name)
    # the sample carries no EVENT group; events are checked on the Plug-in Gait fixtures; only a
    # profiled run writes run_profile (tests/test_profile.py checks it), only a report against a
    # reference reference_curves and gait_scores (tests/test_report_clinical.py)
    assert seen == set(schema.contracts()) - {"events", "run_profile", "reference_curves", "gait_scores"}


def test_every_column_is_documented_once():
    for name, t in schema.contracts().items():
        names = [c["name"] for c in t["columns"]]
        assert len(names) == len(set(names)), name
        assert set(t["keys"]) <= set(names), name
        for c in t["columns"]:
            assert c["type"] in {"string", "int32", "int64", "float64", "bool"}


def test_generated_docs_are_what_the_code_renders():
    """docs/tables.md, cli.md and body.md equal what `gaitware docs` renders, byte for byte."""
    from pipeline import cli
    pages = cli.generated_docs()
    assert set(pages) == {"tables.md", "cli.md", "body.md"}
    stale = [name for name, text in pages.items() if (ROOT / "docs" / name).read_text() != text]
    assert stale == [], f"stale: {stale}: run `gaitware docs`"
    assert schema.markdown().strip() in pages["tables.md"] and "| `knee_r` | `flexion` |" in pages["body.md"]


def test_docs_check_fails_on_a_stale_page(tmp_path):
    from pipeline import cli
    assert cli.main(["docs", "--out", str(tmp_path)]) == 0
    assert cli.main(["docs", "--out", str(tmp_path), "--check"]) == 0
    (tmp_path / "cli.md").write_text((tmp_path / "cli.md").read_text() + "\nhand edit\n")
    assert cli.main(["docs", "--out", str(tmp_path), "--check"]) == 1


def test_docs_quality_checks_are_the_rendered_schema():
    from pipeline.store import quality
    assert quality.markdown() in (ROOT / "docs" / "quality.md").read_text(), "docs/quality.md is stale"


def test_help_lists_stages_and_sql():
    out = subprocess.run([sys.executable, "-m", "pipeline", "--help"], capture_output=True, text=True, check=True)
    for cmd in ("ingest", "sql", "catalog", "all"):
        assert cmd in out.stdout


def test_sql_prints_a_table_and_exports(sample_db, tmp_path):
    derived, _ = sample_db
    run = lambda *a: subprocess.run([sys.executable, "-m", "pipeline", "sql", "--derived", str(derived), *a],  # noqa: E731
                                    capture_output=True, text=True)
    r = run("SELECT trial, status FROM captures ORDER BY trial")
    assert r.returncode == 0 and "Movement_trial" in r.stdout and "ok" in r.stdout
    r = run("SELECT count(*) AS n FROM events", "--format", "csv")
    assert r.stdout.splitlines()[0] == "n"
    r = run("SELECT nonsense FROM captures")
    assert r.returncode == 2 and "nonsense" in r.stderr and "Traceback" not in r.stderr
    r = run("CREATE TABLE x (a INT)")
    assert r.returncode == 2  # read-only


def test_catalog_answers_over_files_older_than_a_column(tmp_path):
    """A table file written before its contract gained a column still reads, NULL there."""
    import pandas as pd

    from pipeline.store import catalog
    path = tmp_path / "tables" / "kinematics_quality" / "dataset=x" / "c.parquet"
    path.parent.mkdir(parents=True)
    pd.DataFrame({"capture_id": ["c"], "marker": ["all"], "rms_m": [0.01]}).to_parquet(path)
    catalog.build(tmp_path)
    con = catalog.connect(tmp_path)
    row = con.execute("SELECT marker, rms_m, tracked FROM kinematics_quality").fetchone()
    con.close()
    assert row == ("all", 0.01, None)


def test_every_relative_link_in_the_docs_resolves():
    """README.md and docs/ link only to files that exist (pages moved into docs/methods/ once)."""
    import re
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if not re.match(r"[a-z]+://", target) and not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert broken == []
