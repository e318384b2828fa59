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

import pyarrow as pa
import pyarrow.parquet as pq

from . import store

COMPACT_MIN_FILES = 64
FOLDER = "compacted"


def _partitions(derived: Path, table: str) -> dict[str, list[Path]]:
    root = derived / "tables" / table
    out: dict[str, list[Path]] = {}
    for f in sorted(root.rglob("*.parquet")) if root.exists() else []:
        out.setdefault(f.parent.relative_to(root).as_posix(), []).append(f)
    return out


def _manifest(derived: Path, files: list[Path]) -> list:
    return [[f.relative_to(derived).as_posix(), (st := f.stat()).st_size, st.st_mtime_ns] for f in files]


def _paths(derived: Path, table: str, part: str) -> tuple[Path, Path]:
    return (derived / FOLDER / table / part / "part.parquet",
            derived / "state" / FOLDER / table / f"{part.replace('/', '__')}.json")


def compact(derived: Path, table: str) -> int:
    """Rewrite the compacted copies of a table's partitions that hold COMPACT_MIN_FILES files or
    more and changed since; drop those of smaller partitions. Returns the partitions rewritten."""
    derived = Path(derived)
    written = 0
    parts = _partitions(derived, table)
    for part, files in parts.items():
        data, state = _paths(derived, table, part)
        if len(files) < COMPACT_MIN_FILES:
            store.remove_outputs(derived, [data.relative_to(derived), state.relative_to(derived)])
            continue
        manifest = _manifest(derived, files)
        if data.exists() and (store.read_json(state) or {}).get("sources") == manifest:
            continue
        merged = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
        store.write_parquet(data, merged)
        store.write_json(state, {"sources": manifest})
        written += 1
    gone = derived / FOLDER / table
    for d in (p for p in gone.glob("*") if p.is_dir()) if gone.exists() else []:
        part = d.relative_to(gone).as_posix()
        if part not in parts:
            data, state = _paths(derived, table, part)
            store.remove_outputs(derived, [data.relative_to(derived), state.relative_to(derived)])
    return written


def files(derived: Path, table: str) -> list[Path]:
    """What to read for a table: per partition, its compacted file if that is current, else its files."""
    derived = Path(derived)
    out = []
    for part, fs in _partitions(derived, table).items():
        data, state = _paths(derived, table, part)
        current = data.exists() and (store.read_json(state) or {}).get("sources") == _manifest(derived, fs)
        out += [data] if current else fs
    return out
