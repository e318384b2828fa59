"""The one runner of the stages' units (a capture, a walk): each unit is skipped when its key
(inputs, version, options, model) and outputs are unchanged, else produced and its tables written
atomically; what it no longer writes is dropped, units that are gone are forgotten, every
failure is recorded with its reason in ``stage_failures`` without stopping the others, and
progress is printed as units finish (in parallel: pipeline.stages.parallel).

``run`` is the per-capture loop of kinematics, gait, dynamics and stabilize; synthesize, retarget
and simulate build their walk units and hand them to ``refresh_all``. Ingest and fit keep their
own units (files, subjects): each produces a row of ``captures`` or ``subjects`` and fails into
that row, not into ``stage_failures``.
"""
from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import pandas as pd

from pipeline import store
from pipeline.stages import parallel
from pipeline.store import fitted_subjects, read, schema


@dataclass(frozen=True)
class Unit:
    """One unit of a stage's work: its id (the file name of its outputs and state), its dataset,
    the key that decides whether it is redone, ``produce()`` -> [(table, file name, DataFrame)],
    and what names its input in an error (a file, a walk)."""
    uid: str
    dataset: str
    key: dict
    produce: Callable
    where: str


@dataclass(frozen=True)
class Stage:
    """What a stage declares, once: its name, its version (a new one re-runs every unit), the
    tables it reads and the tables it writes (each names the stage in schema/tables.toml)."""
    name: str
    version: str
    reads: tuple
    writes: tuple


def failing(exc: Exception):
    """A unit's producer that raises ``exc`` (found before the unit ran: the runner records it
    as the unit's failure, as it would one raised while producing)."""
    def make():
        raise exc
    return make


def reason(where: str, exc: Exception) -> str:
    """One line for a failure of ``where`` (a file, a walk)."""
    if isinstance(exc, ValueError):          # the stages' own errors say what is wrong
        return f"{where}: {exc}"
    tb = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{where}: {type(exc).__name__}: {exc} (at {Path(tb.filename).name}:{tb.lineno})"


def refresh(derived: Path, name: str, uid: str, dataset: str, key: dict, produce, where: str,
            force: bool = False) -> tuple[bool, str | None]:
    """One unit of stage ``name`` (a capture, a walk): skip it when its key and outputs are
    unchanged; else ``produce()`` -> [(table, file name, DataFrame)] (or (None, path under
    DERIVED, bytes) for a file that is not a table), written atomically, the
    outputs it no longer writes dropped, and the key, outputs and error kept in
    DERIVED/state/<name>/<uid>.json. A failure is caught and described (``where`` names the
    input). Returns (rewritten, error)."""
    key = store.as_json(key)
    state = derived / "state" / name / f"{uid}.json"
    old = store.read_json(state)
    if not force and old and old.get("key") == key and all((derived / p).exists() for p in old["outputs"]):
        return False, old.get("error")
    error, outputs = None, []
    try:
        for table, fname, df in produce():
            if table is None:
                store.write_bytes(derived / fname, df)
                outputs.append(Path(fname).as_posix())
            elif df is not None and len(df):
                outputs.append(store.write_table(derived, table, dataset, fname, df).relative_to(derived).as_posix())
    except Exception as exc:  # noqa: BLE001 - one unit's failure must not stop the others
        error = reason(where, exc)
    if old:
        store.remove_outputs(derived, set(old.get("outputs", [])) - set(outputs))
    store.write_json(state, {"key": key, "outputs": outputs, "error": error})
    return True, error


def options_of(derived: Path, name: str, uid: str) -> dict | None:
    """The options stage ``name`` last produced unit ``uid`` with (its state's key), or None."""
    old = store.read_json(Path(derived) / "state" / name / f"{uid}.json")
    return (old or {}).get("key", {}).get("options")


def _produce(work, row: dict, sub: dict, derived: Path, reads: tuple):
    return work(row, sub, {t: read(derived, t, row["dataset"], row["capture_id"]) for t in reads})


def run(derived: Path, name: str, version: str, options: dict, requires: tuple, reads: tuple, work,
        force: bool = False) -> dict:
    """``work(row, subject, tables)`` -> [(table, file name, DataFrame)] for one capture (the file
    name is the capture id, or more than one file of a table per capture); ``requires`` are tables
    the capture must have, ``reads`` every table whose content keys the skip."""
    derived = Path(derived).resolve()
    caps = [r for r in store.read_shared(store.captures_path(derived)).to_dict("records")
            if r["status"] == "ok" and r["kind"] == "dynamic"]
    subjects = fitted_subjects(derived)
    no_subject = [r for r in caps if r["subject_id"] not in subjects]
    todo = [r for r in caps if r["subject_id"] in subjects
            and all(store.table_path(derived, t, r["dataset"], r["capture_id"]).exists() for t in requires)]
    units = []
    for r in todo:
        cid, ds = r["capture_id"], r["dataset"]
        sub = subjects[r["subject_id"]]
        paths = [store.table_path(derived, t, ds, cid) for t in reads]
        key = {"inputs": [store.sha256_file(p) for p in paths if p.exists()], "version": version,
               "options": options, "model": store.sha256_file(derived / sub["model_path"]),
               "markers": [sub.get("marker_set"), sub.get("marker_aliases")]}
        if isinstance(r.get("ik_marker_weights"), str):          # an OpenSim IK setup's weights
            key["markers"].append(r["ik_marker_weights"])
        units.append(Unit(cid, ds, key, partial(_produce, work, r, sub, derived, reads), r["relpath"]))
    written, failed = refresh_all(derived, name, units, force, keep={r["capture_id"] for r in todo})
    return {"captures": len(todo), "written": written, "failed": failed, "ok": len(todo) - failed,
            "skipped_no_subject": len(no_subject)}


def refresh_all(derived: Path, name: str, units: list, force: bool = False, noun: str = "captures",
              keep: set | None = None, mine=lambda state: True) -> tuple[int, int]:
    """Every Unit of stage ``name`` refreshed (in parallel, with progress); then the stage's units
    not in ``keep`` (and ``mine(state)``) forgotten with their outputs (``keep`` None: none,
    for a run over some of the units), and ``stage_failures`` written. Returns (units written
    or dropped, units failed)."""
    calls = [(refresh, (derived, name, u.uid, u.dataset, u.key, u.produce, u.where, force)) for u in units]
    results = parallel.run_units(name, calls, failed=lambda res: res[1] is not None, noun=noun)
    written = sum(rewritten for rewritten, _ in results)
    failed = sum(error is not None for _, error in results)
    if keep is not None:
        written += store.forget(derived, name, keep, mine)
    write_failures(derived, name)
    return written, failed

def write_failures(derived: Path, name: str) -> None:
    """``stage_failures`` of stage ``name``: the last error of each of its units (their state files)."""
    folder = derived / "state" / name
    rows = [{"stage": name, "capture_id": p.stem, "error": st["error"]}
            for p in sorted(folder.glob("*.json") if folder.exists() else [])
            if (st := store.read_json(p)) and st.get("error")]
    store.write_parquet(store.table_dir(derived, "stage_failures") / f"{name}.parquet",
                        schema.to_arrow("stage_failures", pd.DataFrame(rows, columns=["stage", "capture_id", "error"])))
