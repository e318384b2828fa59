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
