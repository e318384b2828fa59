"""The command line on copies of a real run: SQL that cannot write, a database that can be
copied and moved, options checked before anything changes, files that follow the umask, and
the small edges (closed pipes, NULL, empty and truncated results, a missing RAW)."""
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline import cli
from pipeline.store import catalog

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "pipeline"]


def gw(capsys, *argv) -> tuple[int, str, str]:
    """gaitware in this process: (exit status, stdout, stderr); a usage error exits 2 too."""
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (but the run lock, which every run rewrites): its bytes' hash."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock"}


@pytest.fixture
def run_copy(sample_db, tmp_path):
    """A copy of the sample's finished run."""
    derived, _ = sample_db
    return Path(shutil.copytree(derived, tmp_path / "derived"))


WRITES = {  # statement -> its type as refused
    "COPY (SELECT 1 AS x) TO '{d}/tables/captures/captures.parquet' (FORMAT parquet)": "COPY",
    "COPY (SELECT 1 AS x) TO '{o}/x.csv'": "COPY",
    "COPY captures FROM '{o}/x.csv'": "COPY",
    "EXPORT DATABASE '{o}/export'": "EXPORT",
    "ATTACH '{o}/other.duckdb' AS other": "ATTACH",
    "DETACH gait": "DETACH",
    "INSTALL httpfs": "LOAD",
    "LOAD httpfs": "LOAD",
    "SET enable_external_access = true": "SET",
    "RESET threads": "SET",
    "USE memory": "SET",
    "PRAGMA threads = 1": "SET",
    "PRAGMA enable_profiling": "PRAGMA enable_profiling",
    "CREATE TABLE x (a INT)": "CREATE",
    "CREATE TEMP VIEW v AS SELECT 1": "CREATE",
    "INSERT INTO captures (capture_id) VALUES ('x')": "INSERT",
    "UPDATE captures SET status = 'ok'": "UPDATE",
    "DELETE FROM captures": "DELETE",
    "DROP VIEW captures": "DROP",
    "ALTER VIEW captures RENAME TO c": "ALTER",
    "CHECKPOINT": "CALL",
    "VACUUM": "VACUUM",
    "CALL pragma_version()": "CALL",
    "BEGIN TRANSACTION": "TRANSACTION",
    "PREPARE p AS SELECT 1": "PREPARE",
    "EXPLAIN ANALYZE COPY (SELECT 1) TO '{o}/x.csv'": "EXPLAIN ANALYZE",
    "EXPLAIN (ANALYZE /* ) SELECT 1; -- */) COPY (SELECT 'gone' AS capture_id) TO "
    "'{d}/tables/captures/captures.parquet' (FORMAT parquet)": "EXPLAIN ANALYZE",
    "/* a note */ PRAGMA enable_profiling": "PRAGMA enable_profiling",
    "SELECT 1; COPY (SELECT 1) TO '{o}/x.csv'": "COPY",
    "SELECT * FROM enable_profiling(format='json', save_location='{d}/p.json'); SELECT 1": "enable_profiling()",
    "SELECT * FROM enable_logging(level='trace', storage='file', storage_path='{d}/logs')": "enable_logging()",
    "WITH c AS (SELECT * FROM checkpoint()) SELECT * FROM c": "checkpoint()",
    "SELECT * FROM query('SELECT * FROM enable_profiling()')": "query()",
    "SELECT write_log('x')": "write_log()",
    "UPDATE EXTENSIONS": "of a kind gaitware does not know",
    "SELECT pg_sleep(1)": "pg_sleep()",
    # DuckDB's tokenizer counts bytes: a comment of two-byte characters must not shift what is checked
    "EXPLAIN /*" + "é" * 11 + "*/ ANALYZE /*\nSELECT 1; --*/ COPY (SELECT 'gone' AS capture_id) TO "
    "'tables/captures/captures.parquet' (FORMAT parquet)\n-- " + "p" * 200: "EXPLAIN ANALYZE",
    "SELECT 1; PRAGMA /*" + "é" * 20 + "*/ enable_profiling -- version\n-- " + "p" * 100: "PRAGMA enable_profiling",
    "SELECT " + "+".join(["1"] * 600): "nested too deeply",
}
READS = ["SELECT count(*) FROM captures", "WITH c AS (SELECT * FROM captures) SELECT count(*) FROM c",
         "/* first */ EXPLAIN SELECT 1", "EXPLAIN SELECT * FROM captures WHERE subject_name = 'Müller'",
         "FROM captures LIMIT 1", "DESCRIBE captures", "SHOW TABLES", "SUMMARIZE captures",
         "EXPLAIN SELECT * FROM captures", "PRAGMA table_info('captures')", "PRAGMA show_tables",
         "VALUES (1, 'a')", "PIVOT captures ON kind IN ('static', 'dynamic') USING count(*) GROUP BY dataset"]


def test_sql_runs_what_reads_and_refuses_every_write(run_copy, tmp_path, capsys, monkeypatch):
    d, o = run_copy, tmp_path / "outside"
    o.mkdir()
    before = snapshot(d)
    for sql, kind in WRITES.items():
        rc, out, err = gw(capsys, "sql", "--derived", d, sql.format(d=d, o=o))
        assert rc == 2 and "refused" in err and kind in err and len(err.strip().splitlines()) == 1, (sql, err)
    rc, _, err = gw(capsys, "sql", "--derived", d, "PIVOT captures ON kind USING count(*)")
    assert rc == 2 and "list them" in err
    assert list(o.iterdir()) == [] and snapshot(d) == before
    for sql in READS:
        rc, out, err = gw(capsys, "sql", "--derived", d, sql)
        assert rc == 0 and out.strip(), (sql, err)
    # a SELECT reads DERIVED and nothing else: not another file, not the working directory's
    rc, _, err = gw(capsys, "sql", "--derived", d, "SELECT * FROM read_csv('/etc/passwd')")
    assert rc == 2 and "disabled by configuration" in err
    (o / "tables").mkdir()
    (o / "tables" / "secret.csv").write_text("a\n1\n")
    monkeypatch.chdir(o)
    rc, _, err = gw(capsys, "sql", "--derived", d, "SELECT * FROM read_csv('tables/secret.csv')")
    assert rc == 2 and "secret.csv" in err
    rc, out, _ = gw(capsys, "sql", "--derived", d, "SELECT count(*) AS n FROM captures", "--format", "csv")
    assert out.splitlines() == ["n", "4"]


def test_sql_out_never_writes_into_derived_or_raw(run_copy, tmp_path, capsys, monkeypatch):
    d = run_copy
    before, raw_before = snapshot(d), snapshot(ROOT / "raw")
    for fmt, target in (("parquet", d / "tables" / "captures" / "captures.parquet"), ("csv", d / "x.csv"),
                        ("json", d / "tables" / "new.json"), ("csv", ROOT / "raw" / "x.csv")):
        rc, _, err = gw(capsys, "sql", "--derived", d, "SELECT 1 AS x", "--format", fmt, "--out", target)
        assert rc == 2 and "inside" in err, err
    assert snapshot(d) == before and snapshot(ROOT / "raw") == raw_before
    # a run from before DERIVED recorded its RAW: $RAW and ./raw are RAW too
    (d / "state" / "raw.json").unlink()
    monkeypatch.setenv("RAW", str(ROOT / "raw"))
    assert gw(capsys, "sql", "--derived", d, "SELECT 1 AS x", "--format", "csv", "--out", ROOT / "raw" / "x.csv")[0] == 2
    monkeypatch.delenv("RAW")
    monkeypatch.chdir(ROOT)
    assert gw(capsys, "sql", "--derived", d, "SELECT 1 AS x", "--format", "csv", "--out", "raw/pycgm/x.csv")[0] == 2
    assert snapshot(ROOT / "raw") == raw_before
    rc, _, err = gw(capsys, "report", "--derived", d, "--out", d / "reports")
    assert rc == 2 and not (d / "reports").exists()
    out = tmp_path / "c.parquet"
    assert gw(capsys, "sql", "--derived", d, "SELECT capture_id FROM captures", "--format", "parquet",
              "--out", out)[0] == 0
    assert pq.read_table(out).num_rows == 4


def test_copied_and_moved_databases_read_their_own_files(run_copy, tmp_path, capsys, monkeypatch):
    a = run_copy
    b = Path(shutil.copytree(a, tmp_path / "b"))
    moved = a.rename(tmp_path / "moved")
    # the copy loses a capture: only the copy says so
    cap = b / "tables" / "captures" / "captures.parquet"
    t = pq.read_table(cap)
    pq.write_table(t.slice(1), cap)
    count = lambda d: gw(capsys, "sql", "--derived", d, "SELECT count(*) AS n FROM captures",  # noqa: E731
                         "--format", "csv")
    assert count(moved)[1].splitlines()[1] == "4" and count(b)[1].splitlines()[1] == "3"
    n_markers = gw(capsys, "sql", "--derived", moved, "SELECT count(*) AS n FROM markers", "--format", "csv")[1]
    assert int(n_markers.splitlines()[1]) > 100_000
    # from another working directory, with a relative --derived
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert count(Path("..") / "b")[1].splitlines()[1] == "3"
    # the plain DuckDB client opened from inside DERIVED reads the folder it is in
    monkeypatch.chdir(b)
    con = duckdb.connect("gait.duckdb", read_only=True)
    assert con.execute("SELECT count(*) FROM captures").fetchone()[0] == 3
    assert con.execute("SELECT count(*) FROM markers").fetchone()[0] == int(n_markers.splitlines()[1])
    con.close()
    # a catalog made by an older gaitware (its files named where it was made) is remade, with a line
    con = duckdb.connect(str(b / catalog.DB_NAME))
    con.execute("DROP TABLE gaitware_catalog")
    con.execute(f"CREATE OR REPLACE VIEW captures AS SELECT * FROM "
                f"read_parquet('{moved}/tables/captures/captures.parquet')")
    assert con.execute("SELECT count(*) FROM captures").fetchone()[0] == 4     # the folder it was made in
    con.close()
    rc, out, err = count(b)
    assert rc == 0 and out.splitlines()[1] == "3" and "remade" in err and catalog.relocatable(b)
    # a path with a comma, which DuckDB's file search path cannot hold
    comma = Path(shutil.copytree(b, tmp_path / "lab, 2024" / "derived"))
    assert count(comma)[1].splitlines()[1] == "3"
    con = catalog.connect(comma)
    assert con.execute("SELECT count(*) FROM markers").fetchone()[0] == int(n_markers.splitlines()[1])
    con.close()


BAD_OPTIONS = {  # argv -> what the error says
    ("fit", "--mass", "-5"): "-5 kg is not a body mass", ("fit", "--height", "170"): "in centimetres? give 1.7",
    ("fit", "--height", "nan"): "nan m is not a stature", ("fit", "--sex", "X"): "'X' is not one of F, M",
    ("fit", "--mass", "70", "--mass", "80"): "--mass given twice", ("fit", "--mass", "nobody=70"): "no subject 'nobody'",
    ("fit", "--marker-set", "nope"): "no marker set 'nope'", ("fit", "--mass", "pycgm.subject01=4000"): "4000 kg",
    ("ingest", "--fz-min", "0"): "0 N is not a force-plate threshold", ("kinematics", "--cutoff", "-1"): "cutoff",
    ("dynamics", "--load", "back=500kg"): "500 kg is not a carried mass", ("stabilize", "--gain", "0"): "gain K",
    ("stabilize", "--gain", "1.5"): "gain K", ("stabilize", "--tolerance-mm", "0"): "ZMP tolerance",
    ("stabilize", "--period", "0.01"): "gait cycle", ("synthesize", "--dt", "0"): "sample step",
    ("synthesize", "--stairs", "rise=0.9,run=0.28,steps=6"): "stair rise", ("synthesize", "--mass", "0"): "body mass",
    ("synthesize", "--robot", "nope"): "no such robot", ("synthesize", "--subject", "nobody"): "no fitted subject",
    ("retarget", "--max-iterations", "0"): "iterations", ("retarget", "--variant", "nope"): "no human walk has it",
    ("simulate", "--walk", "nope"): "no such walk", ("all", "-j", "-1"): "workers", ("all", "--height", "175"): "centimetres",
}


def test_an_invalid_option_changes_nothing(run_copy, capsys):
    before = snapshot(run_copy)
    for argv, why in BAD_OPTIONS.items():
        rc, out, err = gw(capsys, *argv, "--derived", run_copy)
        assert rc == 2 and why in err, (argv, out, err)
        assert snapshot(run_copy) == before, argv


def subjects(d: Path) -> pd.DataFrame:
    return pd.concat(pd.read_parquet(p) for p in (d / "tables" / "subjects").rglob("*.parquet")).set_index("subject_id")


def test_a_global_mass_fills_only_the_subjects_without_their_own(run_copy, capsys):
    """The sample's Plug-in Gait subject carries 85 kg in its file; OpenSim's subject01 has no
    mass anywhere (it fails without one)."""
    d, pig, osim = run_copy, "pycgm.subject01", "opensim.subject01"
    assert subjects(d).loc[osim, "status"] == "failed" and "--mass SUBJECT_ID=KG" in subjects(d).loc[osim, "error"]
    assert gw(capsys, "fit", "--derived", d, "--mass", "72")[0] == 0
    s = subjects(d)
    assert (s.loc[pig, "mass_kg"], s.loc[pig, "mass_source"]) == (85.0, "file")
    assert (s.loc[osim, "mass_kg"], s.loc[osim, "mass_source"]) == (72.0, "option")
    assert gw(capsys, "fit", "--derived", d, "--mass", "72", "--override")[0] == 0
    assert subjects(d).loc[pig, ["mass_kg", "mass_source"]].tolist() == [72.0, "option"]
    assert gw(capsys, "fit", "--derived", d, "--mass", f"{osim}=61.5", "--height", f"{pig}=1.80")[0] == 0
    s = subjects(d)
    assert s.loc[osim, ["mass_kg", "mass_source"]].tolist() == [61.5, "option"]
    assert s.loc[pig, ["mass_kg", "mass_source", "height_m", "height_source"]].tolist() == [85.0, "file", 1.8, "option"]


def modes(folder: Path) -> set:
    return {(p.is_dir(), p.stat().st_mode & 0o777) for p in folder.rglob("*")}


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_files_follow_the_umask(tmp_path, umask):
    """Tables, state, models, MCAP, PNG strips, the database and the reports of a whole run,
    and a query's --out file."""
    d, r = tmp_path / "derived", tmp_path / "reports"
    script = (f"umask {umask:03o} && {sys.executable} -m pipeline all --raw {ROOT / 'raw'} --derived {d} --strips --profile && "
              f"{sys.executable} -m pipeline report --derived {d} --out {r} && "
              f"{sys.executable} -m pipeline sql --derived {d} 'SELECT 1 AS x' --format csv --out {tmp_path / 'x.csv'}")
    done = subprocess.run(["sh", "-c", script], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    kinds = {p.suffix for p in d.rglob("*") if p.is_file()}
    assert {".parquet", ".json", ".urdf", ".mcap", ".png", ".duckdb"} <= kinds, kinds
    want = {(False, 0o666 & ~umask), (True, 0o777 & ~umask)}
    assert modes(d) == want and modes(r) <= want
    assert (tmp_path / "x.csv").stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_closed_pipe_ends_the_output_quietly(sample_db):
    derived, _ = sample_db
    for argv in (["sql", "--derived", str(derived), "SELECT * FROM markers", "--format", "csv"],
                 ["sql", "--derived", str(derived), "SELECT * FROM markers", "--limit", "0"]):
        proc = subprocess.Popen(CLI + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        proc.stdout.readline()
        proc.stdout.close()
        err = proc.stderr.read()
        assert proc.wait() == 0 and err == "", err


def test_results_say_null_empty_and_what_was_left_out(sample_db, capsys):
    derived, _ = sample_db
    sql = "SELECT NULL::INT AS i, 'nan'::DOUBLE AS f, NULL::VARCHAR AS s, 2.5 AS x"
    _, out, _ = gw(capsys, "sql", "--derived", derived, sql)
    assert out.split() == ["i", "f", "s", "x", "NULL", "nan", "NULL", "2.5"]
    _, out, _ = gw(capsys, "sql", "--derived", derived, sql, "--format", "csv")
    assert out.splitlines()[1] == ",nan,,2.5"
    _, out, _ = gw(capsys, "sql", "--derived", derived, sql, "--format", "json")
    assert out.replace(" ", "").replace("\n", "") == '[{"i":null,"f":null,"s":null,"x":2.5}]'
    _, out, _ = gw(capsys, "sql", "--derived", derived, "SELECT * FROM captures WHERE false")
    assert out.startswith("0 rows (columns: capture_id,")
    _, out, _ = gw(capsys, "sql", "--derived", derived, "SELECT * FROM range(250)")
    assert len(out.splitlines()) == 202 and out.splitlines()[-1] == "50 more rows (use --format csv or --limit)"
    _, out, _ = gw(capsys, "sql", "--derived", derived, "SELECT * FROM range(250)", "--limit", "0")
    assert len(out.splitlines()) == 251


def test_results_of_every_type_print_and_save(sample_db, tmp_path, capsys):
    """Values Python or Parquet cannot hold as they are (infinite dates, years BC, intervals,
    unions) are shown as DuckDB writes them; --out takes a file in a folder that exists."""
    derived, _ = sample_db
    sql = ("SELECT 'infinity'::DATE AS d, 'infinity'::TIMESTAMP AS t, INTERVAL 1 DAY AS i, "
           "DATE '0001-01-01' - 1 AS bc, union_value(a := 1) AS u")
    for fmt in ("table", "csv", "json"):
        rc, out, err = gw(capsys, "sql", "--derived", derived, sql, "--format", fmt)
        assert rc == 0 and "infinity" in out and "1 day" in out and "(BC)" in out, (fmt, err)
    assert gw(capsys, "sql", "--derived", derived, sql, "--format", "parquet", "--out", tmp_path / "t.parquet")[0] == 0
    assert pq.read_table(tmp_path / "t.parquet").column("i").to_pylist() == ["1 day"]
    assert gw(capsys, "sql", "--derived", derived, "SELECT count(*) FROM test_all_types()")[0] == 0
    for out, why in ((tmp_path, "a folder"), (tmp_path / "none" / "x.csv", "does not exist")):
        rc, _, err = gw(capsys, "sql", "--derived", derived, "SELECT 1", "--format", "csv", "--out", out)
        assert rc == 2 and why in err
    assert not (tmp_path / "none").exists()
    rc, _, err = gw(capsys, "sql", "--derived", derived, "--query", str(ROOT / "schema" / "queries" / "bag_loads"))
    assert rc == 2 and "no query" in err


def test_a_missing_or_empty_raw_creates_nothing(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no captures here")
    d = tmp_path / "derived"
    for cmd in ("ingest", "all"):
        for raw in (tmp_path / "nowhere", tmp_path / "empty"):
            rc, _, err = gw(capsys, cmd, "--raw", raw, "--derived", d)
            assert rc == 2 and "--raw DIR (or RAW=DIR with make)" in err and str(raw) in err
    for argv in (["kinematics"], ["catalog"], ["fit", "--raw", tmp_path / "empty"]):
        rc, _, err = gw(capsys, *argv, "--derived", d)
        assert rc == 2 and "--derived DIR" in err, err
    assert not d.exists()


def test_each_command_lists_only_the_options_it_uses():
    commands = cli.build_parser()._subparsers._group_actions[0].choices
    flags = {name: {o for a in p._actions for o in a.option_strings} for name, p in commands.items()}
    workers = {"-j", "--jobs", "--executor", "--scheduler"}
    for name in ("sql", "catalog", "schema"):
        assert not flags[name] & (workers | {"--raw", "--force"}), name
    assert workers <= flags["report"] and not flags["report"] & {"--raw", "--force"}     # its pages over workers
    for name in ("fit", "synthesize"):        # their subjects and walks run one after another
        assert not flags[name] & workers, name
    for name in ("kinematics", "gait", "dynamics", "stabilize", "synthesize", "retarget", "simulate"):
        assert "--raw" not in flags[name], name
    for name in ("ingest", "all", "kinematics", "dynamics", "retarget", "simulate"):
        assert workers <= flags[name], name


@pytest.mark.parametrize("argv, want", [(["all", "-j", "2"], "1"), (["all"], "1"), (["all", "--jobs", "1"], None),
                                        (["all", "-j", "1", "--marker-set", "cgm2"], None), (["all", "-j1"], None),
                                        (["all", "--jobs=1"], None), (["all", "-j", "many"], "1"), (["all", "-j"], "1")])
def test_blas_runs_one_thread_a_worker_unless_one_worker_or_the_user_says(argv, want, monkeypatch):
    """The stages' workers fill the cores: BLAS's threads are one a process, set before the options
    are read (reading some loads numpy); not with -j 1, and never over the user's own."""
    for var in (*cli.BLAS_THREADS, cli.LIMITED_THREADS):
        monkeypatch.setenv(var, "")          # so that the undo restores what was there, set or not
        monkeypatch.delenv(var)
    cli.limit_blas_threads(argv)
    # and says so, for the catalog's compactions to take the cores back while no worker runs
    assert [os.environ.get(v) for v in (*cli.BLAS_THREADS, cli.LIMITED_THREADS)] == [want] * 4
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    monkeypatch.delenv(cli.LIMITED_THREADS, raising=False)
    cli.limit_blas_threads(argv)
    assert [os.environ.get(v) for v in (*cli.BLAS_THREADS, cli.LIMITED_THREADS)] == [None, "4", None, None]
