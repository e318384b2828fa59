"""Compaction of many per-capture files into one per table and dataset (pipeline/store/compact.py):
the same answers, never a stale copy."""
import os
import shutil

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.store import catalog


def _replicate(derived, table, n):
    """n copies of the sample's first file of ``table``, each under its own capture id."""
    src = next((derived / "tables" / table).rglob("*.parquet"))
    t = pq.read_table(src)
    for i in range(n):
        copy = t.set_column(t.schema.get_field_index("walk_id"), "walk_id",
                            pa.array([f"rep{i:03d}"] * t.num_rows))
        pq.write_table(copy, src.parent / f"rep{i:03d}.parquet")
    return src.parent


def test_compacted_answers_equal_the_files_and_never_go_stale(sample_db, tmp_path, monkeypatch):
    from pipeline.store import catalog, compact
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    monkeypatch.setattr(compact, "COMPACT_MIN_FILES", 4)
    part = _replicate(work, "joint_angles", 5)
    q = "SELECT walk_id, variant, count(*) n, sum(angle_rad) s FROM {} GROUP BY ALL ORDER BY ALL"
    files = (work / "tables" / "joint_angles" / "**" / "*.parquet").as_posix()
    before = duckdb.connect().execute(q.format(f"read_parquet('{files}', hive_partitioning = true)")).df()
    catalog.build(work)
    data = work / compact.FOLDER / "joint_angles" / part.name / "part.parquet"
    assert data.exists() and compact.files(work, "joint_angles").count(data) == 1
    after = catalog.connect(work).execute(q.format("joint_angles")).df()
    assert after.equals(before) and len(after) >= 6
    # a capture rewritten after compaction: its partition is read from the files until recompacted
    t = pq.read_table(part / "rep000.parquet")
    pq.write_table(t.slice(0, 10), part / "rep000.parquet")
    assert data not in compact.files(work, "joint_angles")
    catalog.build(work)
    assert data in compact.files(work, "joint_angles")
    n = catalog.connect(work).execute("SELECT count(*) FROM joint_angles WHERE walk_id = 'rep000'").fetchone()[0]
    assert n == 10
    # fewer files than the threshold again: the compacted copy goes
    for f in part.glob("rep*.parquet"):
        f.unlink()
    catalog.build(work)
    assert not data.exists()
    assert catalog.connect(work).execute("SELECT count(*) FROM joint_angles WHERE walk_id LIKE 'rep%'").fetchone()[0] == 0


def test_compactions_take_the_cores_back_only_where_gaitware_limited_them(sample_db, tmp_path, monkeypatch):
    """A run with workers gave this process one Arrow thread (pipeline.LIMITED_THREADS): the
    catalog's compactions, which run when no worker does, have every core the process may use
    meanwhile, and one thread again after. Threads the user limited stay limited."""
    from pipeline import LIMITED_THREADS
    from pipeline.store import compact
    derived = tmp_path / "derived"
    shutil.copytree(sample_db[0], derived)
    during, real = [], compact.compact
    monkeypatch.setattr(compact, "compact", lambda d, t: (during.append(pa.cpu_count()), real(d, t))[1])
    monkeypatch.setenv(LIMITED_THREADS, "")
    monkeypatch.delenv(LIMITED_THREADS)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    before = pa.cpu_count()
    try:
        pa.set_cpu_count(1)
        catalog.build(derived, force=True)              # the user's own limit (or none of ours)
        assert set(during) == {1} and pa.cpu_count() == 1
        during.clear()
        monkeypatch.setenv(LIMITED_THREADS, "1")
        catalog.build(derived, force=True)
        assert set(during) == {max(1, cores)} and pa.cpu_count() == 1, (during, cores)
    finally:
        pa.set_cpu_count(before)
