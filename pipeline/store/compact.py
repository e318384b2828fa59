"""Compaction: one Parquet file per table and dataset once the per-capture files multiply.

The stages write one file per capture (the unit that re-runs skip or redo), and a query over a
thousand small files spends its time opening them. Where a table's dataset partition holds at
least COMPACT_MIN_FILES files, ``compact`` writes them as one file under
DERIVED/compacted/<table>/dataset=<dataset>/part.parquet (row groups of store.ROW_GROUP_ROWS)
with a manifest of the files it holds (name, size, modification time). ``files`` gives the
catalog what to read per partition: the compacted file while its manifest matches the
partition's files exactly, else the files themselves, so a query never reads a stale copy. Every
run ends with ``catalog.build``, which compacts what changed first.
"""
from __future__ import annotations

from pathlib import Path

import pyarrow.dataset as ds

from pipeline import store
from pipeline.store import schema

COMPACT_MIN_FILES = 64
FOLDER = "compacted"


def _partitions(derived: Path, table: str) -> dict[str, list[Path]]:
    root = store.table_dir(derived, table)
    out: dict[str, list[Path]] = {}
    for f in sorted(root.rglob("*.parquet")) if root.exists() else []:
        out.setdefault(f.parent.relative_to(root).as_posix(), []).append(f)
    return out


def _manifest(derived: Path, files: list[Path]) -> list:
    return [[f.relative_to(derived).as_posix(), (st := f.stat()).st_size, st.st_mtime_ns] for f in files]


def _paths(derived: Path, table: str, part: str) -> tuple[Path, Path]:
    return (derived / FOLDER / table / part / "part.parquet",
            derived / "state" / FOLDER / table / f"{part.replace('/', '__')}.json")


def _current(derived: Path, table: str, part: str, files: list[Path]) -> tuple[bool, list]:
    """(the compacted copy of a partition matches its files, their manifest)."""
    data, state = _paths(derived, table, part)
    manifest = _manifest(derived, files)
    return data.exists() and (store.read_json(state) or {}).get("sources") == manifest, manifest


def compact(derived: Path, table: str) -> list[Path]:
    """Rewrite the compacted copies of a table's partitions that hold COMPACT_MIN_FILES files or
    more and changed since; drop those of smaller partitions (and of partitions gone). Returns
    what to read for the table, as ``files`` does."""
    derived = Path(derived)
    parts = _partitions(derived, table)
    out = []
    for part, fs in parts.items():
        data, state = _paths(derived, table, part)
        if len(fs) < COMPACT_MIN_FILES:
            store.remove_outputs(derived, [data.relative_to(derived), state.relative_to(derived)])
            out += fs
            continue
        current, manifest = _current(derived, table, part, fs)
        if not current:
            # one dataset read (Arrow's threads over the files: half the time of a read a file), in
            # the contract's columns (a file written before a column was added has it null), and
            # streamed: a partition of a large run does not fit in memory
            contract = schema.arrow_schema(table)
            sources = ds.dataset([str(f) for f in fs], format="parquet", schema=contract)
            store.write_parquet_batches(data, contract, sources.to_batches())
            store.write_json(state, {"sources": manifest})
        out.append(data)
    gone = derived / FOLDER / table
    for d in (p for p in gone.glob("*") if p.is_dir()) if gone.exists() else []:
        part = d.relative_to(gone).as_posix()
        if part not in parts:
            data, state = _paths(derived, table, part)
            store.remove_outputs(derived, [data.relative_to(derived), state.relative_to(derived)])
    return out


def files(derived: Path, table: str) -> list[Path]:
    """What to read for a table, without writing: per partition, its compacted file if that is
    current, else its files."""
    derived = Path(derived)
    out = []
    for part, fs in _partitions(derived, table).items():
        out += [_paths(derived, table, part)[0]] if _current(derived, table, part, fs)[0] else fs
    return out
