"""The database as it grows (issue 9): the sample's joint angles replicated to 1,000 captures
(one file each, as the stages write them), a query over every frame through the database's
view (which reads the compacted copy, pipeline/store/compact.py) against the same query over one
compacted file, and over the 1,000 files themselves. Prints `bench: name = value unit` lines.
"""
import tempfile
import time

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
from common import sample_derived

from pipeline import store
from pipeline.stages import kinematics
from pipeline.store import catalog, compact, readonly

CAPTURES = 1000
QUERY = "SELECT joint, dof, count(*) AS frames, avg(angle_rad), min(angle_rad), max(angle_rad) FROM {} GROUP BY ALL"


def best(con, sql, n=5):
    con.execute(sql).fetchall()
    out = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        con.execute(sql).fetchall()
        out = min(out, time.perf_counter() - t0)
    return out


def main():
    with tempfile.TemporaryDirectory() as tmp:
        derived = sample_derived(tmp, (kinematics.run,))
        src = next((derived / "tables" / "joint_angles").rglob("*.parquet"))
        t = pq.read_table(src)
        col = t.schema.get_field_index("walk_id")
        for i in range(CAPTURES - 1):
            pq.write_table(t.set_column(col, "walk_id", pa.array([f"copy{i:04d}"] * t.num_rows)),
                           src.parent / f"copy{i:04d}.parquet", row_group_size=store.ROW_GROUP_ROWS, compression="zstd")
        raw = duckdb.connect()
        pattern = (derived / "tables" / "joint_angles" / "**" / "*.parquet").as_posix()
        t_files = best(raw, QUERY.format(f"read_parquet('{pattern}', hive_partitioning = true)"))
        t0 = time.perf_counter()
        catalog.build(derived)
        t_build = time.perf_counter() - t0
        one = derived / compact.FOLDER / "joint_angles" / src.parent.name / "part.parquet"
        t_one = best(raw, QUERY.format(f"read_parquet('{one.as_posix()}', hive_partitioning = true)"))
        con = catalog.connect(derived)
        t_db = best(con, QUERY.format("joint_angles"))
        rows = con.execute("SELECT count(*) FROM joint_angles").fetchone()[0]
        groups = pq.ParquetFile(one).metadata.num_row_groups
        print(f"  {CAPTURES} captures, {rows:,} rows; one file: {groups} row groups; query: {t_db * 1e3:.0f} ms "
              f"through the database, {t_one * 1e3:.0f} ms on the compacted file, {t_files * 1e3:.0f} ms on the "
              f"{CAPTURES} files")
        print(f"bench: sql_fragmented_vs_compacted_x = {t_db / t_one:.2f} x")
        print(f"bench: sql_uncompacted_files_vs_compacted_x = {t_files / t_one:.2f} x")
        print(f"bench: sql_compaction_s = {t_build:.2f} s")
        print(f"bench: sql_rows_per_s = {rows / t_db:.0f} rows/s")
        t_check = float("inf")
        for _ in range(5):      # what gaitware sql spends telling that a statement only reads
            t0 = time.perf_counter()
            readonly.check_reads(QUERY.format("joint_angles"))
            t_check = min(t_check, time.perf_counter() - t0)
        print(f"bench: sql_read_check_ms = {t_check * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
