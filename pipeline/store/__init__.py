"""The derived store: atomic Parquet/JSON writes, per-capture state, the run lock.

Layout under DERIVED::

    tables/<table>/dataset=<dataset>/<capture_id>.parquet   per-capture tables (hive-partitioned)
    tables/captures/captures.parquet                        the catalog of files found
    state/<stage>/<capture_id>.json                         what produced those files (hash, version)
    gait.duckdb                                             views over tables/ (see catalog.py)
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
import threading
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.io import timing
from pipeline.io.identity import safe_name  # noqa: F401 - the store's file names
from pipeline.store import schema

ROW_GROUP_ROWS = 256_000


@timing.timed("state")
def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


_UMASK_LOCK = threading.Lock()


def umask() -> int:
    """The process's umask, read without changing it where Linux tells it (os.umask can only
    be read by setting it, which races with threads creating files)."""
    with contextlib.suppress(OSError, StopIteration, ValueError):
        with open("/proc/self/status") as fh:
            return int(next(ln for ln in fh if ln.startswith("Umask:")).split()[1], 8)
    with _UMASK_LOCK:         # two of our threads (the catalog's compactions) never leave it changed
        old = os.umask(0o022)
        os.umask(old)
    return old


def file_mode() -> int:
    """The mode a file created now gets (0666 less the umask), so that a lab sharing DERIVED
    through its group or its umask sees our files as it sees its own."""
    return 0o666 & ~umask()


@timing.timed("write")
def _replace_atomically(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        # mkstemp makes its files 0600 whatever the umask
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _keyed(schema: pa.Schema) -> list[str] | bool:
    """The columns to dictionary-encode: those whose values repeat (names, ids, flags, frames),
    not the measured floats (Arrow tries a dictionary on each, and on floats it only costs;
    measured on a run's 766 files: a third less write time, a quarter smaller files)."""
    return [f.name for f in schema if not pa.types.is_floating(f.type)] or False


def write_parquet(path: Path, table: pa.Table) -> None:
    """Write beside, then rename: readers see the old file or the new one, never half."""
    write_parquet_batches(path, table.schema, table.to_batches())


def write_parquet_batches(path: Path, schema: pa.Schema, batches) -> None:
    """Record batches (an iterable) written as one file, as ``write_parquet``: row groups of
    ROW_GROUP_ROWS (an empty stream: one empty group), zstd, dictionaries for keys (``_keyed``),
    holding one row group in memory rather than the table."""
    def write(tmp):
        with pq.ParquetWriter(tmp, schema, compression="zstd", use_dictionary=_keyed(schema)) as out:
            held, rows, groups = [], 0, 0
            for batch in batches:
                held.append(batch)
                rows += batch.num_rows
                while rows >= ROW_GROUP_ROWS:
                    t = pa.Table.from_batches(held, schema)
                    out.write_table(t.slice(0, ROW_GROUP_ROWS), row_group_size=ROW_GROUP_ROWS)
                    held, rows, groups = t.slice(ROW_GROUP_ROWS).to_batches(), rows - ROW_GROUP_ROWS, groups + 1
            if rows or not groups:         # an empty stream: one empty group, as write_parquet's
                out.write_table(pa.Table.from_batches(held, schema), row_group_size=ROW_GROUP_ROWS)
    _replace_atomically(path, write)


def write_json(path: Path, obj) -> None:
    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True, default=str)
    _replace_atomically(path, w)


def write_text(path: Path, text: str) -> None:
    _replace_atomically(path, lambda tmp: Path(tmp).write_text(text))


def write_bytes(path: Path, data: bytes) -> None:
    _replace_atomically(path, lambda tmp: Path(tmp).write_bytes(data))


def as_json(obj):
    """obj as it reads back from JSON (tuples become lists), so that a stored key compares equal."""
    return json.loads(json.dumps(obj))


@timing.timed("state")
def read_json(path: Path):
    try:
        with open(path) as fh:
            return json.load(fh)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def table_dir(derived: Path, table: str) -> Path:
    """The folder of a table's files."""
    return derived / "tables" / table


def captures_path(derived: Path) -> Path:
    """The ``captures`` table's one file."""
    return table_dir(derived, "captures") / "captures.parquet"


def table_path(derived: Path, table: str, dataset: str, capture_id: str) -> Path:
    return table_dir(derived, table) / f"dataset={safe_name(dataset)}" / f"{capture_id}.parquet"


@timing.timed("write")
def write_table(derived: Path, table: str, dataset: str, capture_id: str, df) -> Path:
    path = table_path(derived, table, dataset, capture_id)
    write_parquet(path, schema.to_arrow(table, df))
    return path


def remove_outputs(derived: Path, paths) -> None:
    for p in paths or []:
        with contextlib.suppress(FileNotFoundError):
            (derived / p).unlink()


def forget(derived: Path, stage: str, keep: set, mine=lambda state: True) -> int:
    """Drop the units of ``stage`` (DERIVED/state/<stage>/<uid>.json) not in ``keep`` and their
    outputs (a capture or walk that is gone); ``mine(state)``: only those this run owns. Returns
    the number dropped."""
    folder = derived / "state" / stage
    dropped = 0
    for sp in sorted(folder.glob("*.json")) if folder.exists() else []:
        st = read_json(sp) or {}
        if sp.stem not in keep and mine(st):
            remove_outputs(derived, st.get("outputs", []))
            sp.unlink()
            dropped += 1
    return dropped


class LockedError(RuntimeError):
    pass


@contextlib.contextmanager
def run_lock(derived: Path):
    """One run at a time per DERIVED folder."""
    derived.mkdir(parents=True, exist_ok=True)
    fh = open(derived / ".lock", "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise LockedError(f"another gaitware run holds {derived / '.lock'}; wait for it to finish "
                          f"(or point DERIVED elsewhere)") from None
    try:
        fh.write(str(os.getpid()))
        fh.flush()
        # a run killed mid-write leaves its temporaries (never read: they are not *.parquet); the
        # lock says no writer is alive, so they go
        for tmp in derived.rglob(".*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def read_file(path: Path, columns: list[str] | None = None) -> pd.DataFrame:
    """One Parquet file (its ``columns``, default all) as a frame: Arrow's reader, then pandas.

    The same frame as ``pandas.read_parquet``'s for the files gaitware writes (no index in their
    pandas metadata), in half its time on a capture's small files."""
    return _arrow(path, columns).to_pandas()


def _arrow(path: Path, columns: list[str] | None = None) -> pa.Table:
    """One Parquet file as an Arrow table: the file's reader, not a dataset's (``pq.read_table``
    discovers a dataset of one file: 0.5 ms more a file, a third of a small file's read)."""
    with pq.ParquetFile(path) as f:
        if columns and (missing := sorted(set(columns) - set(f.schema_arrow.names))):
            raise KeyError(f"{path}: no column {', '.join(missing)}")      # the file's reader would leave them out
        return f.read(columns=columns)


# a file every unit reads whole (the captures table, the subjects' rows) -> (its identity, its
# frame): read again only when it changed. A few files a run, so nothing is evicted
_SHARED: dict[Path, tuple[tuple, pd.DataFrame]] = {}


def read_shared(path: Path) -> pd.DataFrame:
    """``read_file`` of a file that every unit of a run reads whole, read again only when it has
    changed since this process last read it.

    At 10,370 captures the captures table took 342 ms to read (by hand, on this machine), and each
    walk read it twice (retargeting, the physics replay): 0.7 s a capture, growing with the
    archive. The file's identity (inode, size, times) tells a change: a write is a rename, so
    a new inode.

    Parameters
    ----------
    path : Path
        A Parquet file: the captures table, a subjects file.

    Returns
    -------
    pandas.DataFrame
        Its rows. Each caller gets its own copy (by hand, 1.2 ms for 10,370 captures), so an
        edit reaches no other caller.
    """
    path = Path(path).absolute()
    now = _identity(path)
    held = _SHARED.get(path)
    if held is None or held[0] != now:
        held = _SHARED[path] = (now, read_file(path))
    return held[1].copy()


def fitted_subjects(derived: Path) -> dict:
    files = list(table_dir(derived, "subjects").rglob("*.parquet"))
    return {r["subject_id"]: r for p in files for r in read_shared(p).to_dict("records") if r["status"] == "ok"}


# a walks file -> (its identity, its records): a run reads the whole walks table at three stages,
# and only the files written since need reading again
_WALK_RECORDS: dict[Path, tuple[tuple, list[dict]]] = {}


def _identity(path: Path) -> tuple:
    # of the file opened, not of its name: on NFS opening revalidates what a stat may have cached
    with open(path, "rb") as fh:
        st = os.fstat(fh.fileno())
    return st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def walks(derived: Path) -> list[dict]:
    """Every ``walks`` row, with the dataset its file is under (each caller gets records of its own)."""
    root = table_dir(derived, "walks")
    files = sorted(root.rglob("*.parquet"))
    known = {p: _identity(p) for p in files}
    for gone in [p for p in _WALK_RECORDS if root in p.parents and p not in known]:
        del _WALK_RECORDS[gone]
    fresh = [p for p in files if _WALK_RECORDS.get(p, (None,))[0] != known[p]]
    frames = [read_file(p).assign(dataset=p.parent.name.split("=", 1)[-1]) for p in fresh]
    # one to_dict per kind of file, not one a file (its cost is per call): files of one kind agree
    # in columns and types, so their records are the same as one file's at a time (a column all
    # null in one file is object there, bool in another: those are two kinds)
    kinds: dict[tuple, list[int]] = {}
    for k, f in enumerate(frames):
        kinds.setdefault(tuple(f.dtypes.items()), []).append(k)
    for ks in kinds.values():
        rows = iter(pd.concat([frames[k] for k in ks], ignore_index=True).to_dict("records"))
        for k in ks:
            _WALK_RECORDS[fresh[k]] = (known[fresh[k]], [next(rows) for _ in range(len(frames[k]))])
    return [dict(r) for p in files for r in _WALK_RECORDS[p][1]]


@timing.timed("read")
def read_rows(path: Path, **equal) -> pd.DataFrame:
    """The rows of one table file whose columns equal the values given (``walk_id=..., variant=...``),
    filtered in Arrow before pandas sees them."""
    import pyarrow.compute as pc
    t = _arrow(path)
    mask = None
    for column, value in equal.items():
        m = pc.equal(t[column], value)
        mask = m if mask is None else pc.and_(mask, m)
    return (t if mask is None else t.filter(mask)).to_pandas()


@timing.timed("read")
def read(derived: Path, table: str, dataset: str, cid: str) -> pd.DataFrame | None:
    p = table_path(derived, table, dataset, cid)
    return read_file(p) if p.exists() else None
