"""The per-capture loop the later stages share: find the captures whose inputs exist and whose
subject is fitted, skip those whose inputs, model, stage version and options are unchanged,
run the stage's work on the rest, write its tables atomically and drop what it no longer writes.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd

from . import store


def fitted_subjects(derived: Path) -> dict:
    files = list((derived / "tables" / "subjects").rglob("*.parquet"))
    return {r["subject_id"]: r for p in files for r in pd.read_parquet(p).to_dict("records") if r["status"] == "ok"}


def read(derived: Path, table: str, dataset: str, cid: str) -> pd.DataFrame | None:
    p = store.table_path(derived, table, dataset, cid)
    return pd.read_parquet(p) if p.exists() else None


def run(derived: Path, name: str, version: str, options: dict, requires: tuple, reads: tuple, work,
        force: bool = False) -> dict:
    """``work(row, subject, tables)`` -> [(table, file name, DataFrame)] for one capture (the file
    name is the capture id, or more than one file of a table per capture); ``requires`` are tables
    the capture must have, ``reads`` every table whose content keys the skip."""
    derived = Path(derived).resolve()
    caps = pd.read_parquet(derived / "tables" / "captures" / "captures.parquet")
    subjects = fitted_subjects(derived)
    todo = [r for r in caps.to_dict("records") if f"{r['dataset']}.{r['subject']}" in subjects
            and all(store.table_path(derived, t, r["dataset"], r["capture_id"]).exists() for t in requires)]
    written, t0 = 0, time.monotonic()
    for n, r in enumerate(todo, start=1):
        cid, ds = r["capture_id"], r["dataset"]
        sub = subjects[f"{ds}.{r['subject']}"]
        paths = [store.table_path(derived, t, ds, cid) for t in reads]
        key = {"inputs": [store.sha256_file(p) for p in paths if p.exists()], "version": version,
               "options": options, "model": store.sha256_file(derived / sub["model_path"])}
        state = derived / "state" / name / f"{cid}.json"
        old = store.read_json(state)
        if not force and old and old.get("key") == key and all((derived / p).exists() for p in old["outputs"]):
            continue
        tables = {t: read(derived, t, ds, cid) for t in reads}
        outputs = [store.write_table(derived, table, ds, fname, df).relative_to(derived).as_posix()
                   for table, fname, df in work(r, sub, tables) if df is not None and len(df)]
        if old:
            store.remove_outputs(derived, set(old.get("outputs", [])) - set(outputs))
        store.write_json(state, {"key": key, "outputs": outputs})
        written += 1
        print(f"[{name}] {n}/{len(todo)} captures, {time.monotonic() - t0:.1f}s", file=sys.stderr, flush=True)
    return {"captures": len(todo), "written": written}
