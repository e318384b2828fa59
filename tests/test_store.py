"""The store's Parquet files: what a stage writes reads back as written, by our reader and by pandas'."""
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import store

DICTIONARY = {"PLAIN_DICTIONARY", "RLE_DICTIONARY"}


def test_every_table_file_reads_back_as_pandas_reads_it_with_its_keys_in_a_dictionary(sample_db):
    """Every file of the sample's run: ``store.read_file`` (the file's reader) gives pandas' own
    frame, and ``read_rows`` its rows of one walk; the ids and names are dictionary-encoded and
    the measured floats are not (a dictionary of floats that never repeat only costs)."""
    derived, _ = sample_db
    files = sorted((derived / "tables").rglob("*.parquet"))
    assert len(files) > 90
    floats = keyed = 0
    for f in files:
        pd.testing.assert_frame_equal(store.read_file(f), pd.read_parquet(f), check_exact=True)
        meta = pq.ParquetFile(f).metadata
        if meta.num_rows == 0:
            continue
        for field, k in zip(meta.schema.to_arrow_schema(), range(meta.num_columns)):
            encodings = set(meta.row_group(0).column(k).encodings)
            if pa.types.is_floating(field.type):
                assert not encodings & DICTIONARY, (f, field.name, encodings)
                floats += 1
            elif field.name in ("capture_id", "walk_id", "variant", "joint", "label"):
                assert encodings & DICTIONARY, (f, field.name, encodings)
                keyed += 1
    assert floats > 500 and keyed > 100
    # a file of several walks and variants (a capture's stabilize file keeps the walk as measured too)
    path = next(f for f in sorted((derived / "tables" / "pelvis_pose").rglob("*.parquet"))
                if len(pd.read_parquet(f)[["walk_id", "variant"]].drop_duplicates()) > 1)
    every = pd.read_parquet(path)
    wid, variant = every.iloc[-1][["walk_id", "variant"]]
    mine = every[(every.walk_id == wid) & (every.variant == variant)].reset_index(drop=True)
    assert 0 < len(mine) < len(every)
    pd.testing.assert_frame_equal(store.read_rows(path, walk_id=wid, variant=variant), mine, check_exact=True)


def test_walks_reads_a_rewritten_file_again_and_gives_each_caller_its_own_records(sample_db, tmp_path):
    """``store.walks`` keeps the records of the files it has read (a run reads the table at three
    stages): a file rewritten since (the same size, a new value) is read again, a new file is
    added, and a caller's edit of its records reaches no other caller."""
    import shutil

    derived, _ = sample_db
    src = sorted((derived / "tables" / "walks").rglob("*.parquet"))[0]
    part = tmp_path / "tables" / "walks" / "dataset=lab"
    part.mkdir(parents=True)
    shutil.copy(src, part / "a.parquet")
    first = store.walks(tmp_path)
    assert first and {r["dataset"] for r in first} == {"lab"}
    first[0]["walk_id"] = "edited"
    again = store.walks(tmp_path)
    assert again[0]["walk_id"] == pd.read_parquet(src)["walk_id"].iloc[0]
    t = pq.read_table(part / "a.parquet")
    ids = [("X" + w[1:]) for w in t["walk_id"].to_pylist()]          # new values, as long
    store.write_parquet(part / "a.parquet", t.set_column(t.schema.get_field_index("walk_id"), "walk_id", pa.array(ids)))
    shutil.copy(src, part / "b.parquet")
    now = store.walks(tmp_path)
    assert [r["walk_id"] for r in now] == ids + [r["walk_id"] for r in again]


def test_read_shared_reads_a_file_once_until_it_is_rewritten_and_gives_each_caller_its_own_frame(tmp_path, monkeypatch):
    """``store.read_shared`` (the captures table and the subjects' rows, which every walk's unit
    reads whole) reads a file once while it is unchanged: three calls, one read; a caller's edit
    of its frame reaches no other caller; a rewrite of the same size with new values is read
    again."""
    path = tmp_path / "captures.parquet"
    store.write_parquet(path, pa.table({"capture_id": ["a", "b"], "x_m": [1.0, 2.0]}))
    reads = []
    real = store.read_file
    monkeypatch.setattr(store, "read_file", lambda p, columns=None: reads.append(p) or real(p, columns))
    first = store.read_shared(path)
    first.loc[0, "x_m"] = 99.0
    first["extra"] = 1
    again = store.read_shared(path)
    assert list(again["x_m"]) == [1.0, 2.0] and "extra" not in again
    store.read_shared(path)
    assert reads == [path]
    size = path.stat().st_size
    store.write_parquet(path, pa.table({"capture_id": ["a", "b"], "x_m": [3.0, 4.0]}))
    assert path.stat().st_size == size           # only the rename's new inode tells the change
    assert list(store.read_shared(path)["x_m"]) == [3.0, 4.0] and reads == [path, path]


def test_batches_are_written_in_row_groups_of_the_set_size_whatever_the_batches(tmp_path, monkeypatch):
    """``write_parquet_batches`` (compaction's writer, one row group in memory; ``write_parquet``
    is it over a table's batches) writes the rows it is given, in order, in row groups of
    ROW_GROUP_ROWS across batches that straddle the groups' edges (one spans two), the keys in
    dictionaries; an empty stream is one empty group, as Arrow's own writer makes of an empty
    table."""
    import numpy as np
    monkeypatch.setattr(store, "ROW_GROUP_ROWS", 1000)
    n = 3517
    t = pa.table({"walk_id": [f"w{k % 7}" for k in range(n)], "frame": np.arange(n, dtype=np.int32),
                  "x_m": np.random.default_rng(1).normal(size=n)})
    cuts = [0, 1, 640, 999, 1000, 3100, n]           # one batch spans two groups' edges
    store.write_parquet_batches(tmp_path / "batches.parquet", t.schema,
                                (t.slice(a, b - a).to_batches()[0] for a, b in zip(cuts, cuts[1:])))
    written = pq.ParquetFile(tmp_path / "batches.parquet")
    groups = lambda f: [f.metadata.row_group(k).num_rows for k in range(f.num_row_groups)]  # noqa: E731
    assert groups(written) == [1000, 1000, 1000, 517]
    assert written.read().equals(t)
    assert [bool(set(written.metadata.row_group(0).column(k).encodings) & DICTIONARY) for k in range(3)] == [True, True, False]
    store.write_parquet_batches(tmp_path / "empty.parquet", t.schema, iter([]))
    pq.write_table(t.schema.empty_table(), tmp_path / "arrow_empty.parquet")
    empty, arrow_empty = pq.ParquetFile(tmp_path / "empty.parquet"), pq.ParquetFile(tmp_path / "arrow_empty.parquet")
    assert groups(empty) == groups(arrow_empty) and empty.read().equals(t.schema.empty_table())
