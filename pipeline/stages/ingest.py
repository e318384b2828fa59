"""Ingest stage: every capture file under RAW into the per-capture tables and ``captures``.

Inputs: ``*.c3d`` and OpenSim ``*.trc`` (+ ``<name>_grf.mot`` and its ``.xml``, and OpenSim's inverse
kinematics ``<name>_ik.mot``: rawfs.companions, part of the capture's key) anywhere under
RAW (the first folder is the dataset); the optional ``gaitware.toml`` of RAW and of each dataset
(pipeline.io.identity) and OpenSim Scale/IK/ID setups beside TRC files (their subject, mass,
height, marker weights, and where OpenSim's inverse dynamics of the walk lie, also in its key).
Outputs (schema/tables.toml): captures, markers, model_outputs, plates, force_plates,
force_plates_point, events. Each capture's subject and condition come from pipeline.io.identity.

Each capture is independent: a bad file becomes a ``failed`` row with its reason and costs
nothing else. A capture whose content hash, stage version and options are unchanged is
skipped, and nothing is rewritten.
"""
from __future__ import annotations

import hashlib
import json
import posixpath
import re
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import pandas as pd

from pipeline import __version__, store
from pipeline.io import c3dtables, identity, labconfig, opensim_files, osim_model, rawfs
from pipeline.io.c3dfile import C3DError, read_c3d
from pipeline.stages import parallel
from pipeline.stages.runner import Stage
from pipeline.store import schema

INGEST_VERSION = "7"
MIN_FRAMES = 3       # a walk's velocities and accelerations need a frame either side
EXTENSIONS = (".c3d", ".trc")
PER_CAPTURE_TABLES = ("markers", "model_outputs", "plates", "force_plates", "force_plates_point", "events")
STAGE = Stage("ingest", INGEST_VERSION, reads=(), writes=("captures", *PER_CAPTURE_TABLES))
STATIC_NAME = re.compile(r"(static|calib|standing|neutral|(^|[_\-\s])cal($|[_\-\s\d]))", re.IGNORECASE)
# a folder holding standing trials (a study's P01/Static/P01_01.c3d)
STATIC_FOLDER = re.compile(rf"^({identity.STATIC_WORDS})[\s_\-]*\d*$", re.IGNORECASE)
STATIC_MOVEMENT_M = 0.15


def named_static(relpath: str) -> bool:
    """The file's name, or a folder it sits in below its dataset, says it is a standing trial."""
    parts = relpath.split("/")
    return bool(STATIC_NAME.search(parts[-1].rsplit(".", 1)[0])) or any(STATIC_FOLDER.match(p) for p in parts[1:-1])


@dataclass(frozen=True)
class IngestOptions:
    fz_min_n: float = 20.0       # CoP threshold on the normal force, N
    zeroing: str = "file"        # file | start | none (see c3dtables.plate_tables)


def path_identity(relpath: str) -> dict:
    """dataset, trial and the stable capture_id of a relative path (who the capture is of is
    pipeline.io.identity's, over all captures)."""
    parts = relpath.split("/")
    stem = parts[-1].rsplit(".", 1)[0]
    dataset = parts[0] if len(parts) > 1 else "default"
    body = ".".join(parts[:-1] + [stem]) if len(parts) > 1 else stem
    return {"dataset": dataset, "trial": stem, "capture_id": store.safe_name(body)}


def _kind(relpath: str, movement_m: float) -> str:
    if named_static(relpath):
        return "static"
    if np.isfinite(movement_m) and movement_m < STATIC_MOVEMENT_M:
        return "static"
    return "dynamic"


def _c3d_tables(path: Path, cid: str, opts: IngestOptions, relpath: str) -> tuple[dict, dict, list[str]]:
    f = read_c3d(path)
    notes = list(f.warnings)
    if f.n_frames < 1:
        raise C3DError(f"{path.name}: no frames")
    markers, model = c3dtables.point_tables(f, cid, notes)
    movement = c3dtables.movement_extent_m(markers)
    moving = _kind(relpath, movement) == "dynamic"
    plates, fp, fpp = c3dtables.plate_tables(f, cid, notes, fz_min=opts.fz_min_n, zeroing=opts.zeroing, moving=moving)
    events = c3dtables.event_table(f, cid)
    company = (f.strings("MANUFACTURER", "COMPANY") or [None])[0]
    names = f.strings("MANUFACTURER", "SOFTWARE")[:1] + f.strings("MANUFACTURER", "VERSION_LABEL")[:1]
    software = " ".join(x for x in names if x) or None
    yscreen = (f.strings("POINT", "Y_SCREEN") or ["+Z"])[0] or "+Z"
    meta = {"format": "c3d", "manufacturer": company, "software": software, "processor": f.processor,
            "storage": f.storage, "point_rate_hz": f.point_rate, "analog_rate_hz": f.analog_rate,
            "frame_count": f.n_frames, "first_frame": f.first_frame,
            "marker_count": int(markers["marker"].nunique()) if len(markers) else 0,
            "model_output_count": int(model["output"].nunique()) if len(model) else 0,
            "analog_count": int(f.analog.shape[1]), "plate_count": int(f.number("FORCE_PLATFORM", "USED", 0) or 0),
            "event_count": len(events), "vertical_axis": yscreen, "movement_m": movement,
            **c3dtables.subject_parameters(f)}
    meta["body_source"] = "PROCESSING" if meta.get("body_mass_kg") or meta.get("height_m") else None
    tables = {"markers": markers, "model_outputs": model, "plates": plates, "force_plates": fp,
              "force_plates_point": fpp, "events": events}
    return meta, tables, notes


def _companions(path: Path) -> list[Path]:
    """The files beside a capture its reader may read (rawfs.companions), as local paths."""
    return [path.with_name(PurePosixPath(c).name) for c in rawfs.companions(path.name)]


def _trc_tables(path: Path, cid: str, opts: IngestOptions, id_results: tuple | None = None) -> tuple[dict, dict, list[str]]:
    trc = opensim_files.read_trc(path)
    notes = ["OpenSim y-up lab frame rotated to z-up: (x, y, z) -> (x, -z, y)"]
    xyz = opensim_files.trc_markers_m(trc)
    n, k = xyz.shape[:2]
    frames = np.arange(1, n + 1)
    times = (frames - 1) / trc.rate
    labels = c3dtables.unique_labels(trc.labels, notes)
    markers = pd.DataFrame({"capture_id": cid, "frame": np.repeat(frames, k).astype(np.int32),
                            "time_s": np.repeat(times, k), "marker": np.tile(np.asarray(labels, dtype=object), n),
                            "x_m": xyz[:, :, 0].ravel(), "y_m": xyz[:, :, 1].ravel(), "z_m": xyz[:, :, 2].ravel(),
                            "residual_m": np.nan})
    tables = {"markers": markers}
    analog_rate = 0.0
    plate_count = 0
    t0 = float(trc.times[0]) if np.isfinite(trc.times[0]) else 0.0
    ik = path.with_name(path.stem + "_ik.mot")
    # OpenSim's own inverse kinematics and dynamics of this walk: its references
    results = [(ik.name, ik.read_text(errors="replace"), "inverse kinematics")] if ik.exists() else []
    if id_results and id_results[1] is not None:
        results.append((id_results[0], id_results[1], "inverse dynamics"))
    elif id_results:
        notes.append(id_results[2])
    outputs = []
    for name, text, what in results:
        try:
            out = opensim_files.storage_outputs(opensim_files.parse_storage(text, name), cid, trc.rate, n, t0)
        except opensim_files.OpenSimFileError as exc:       # a reference beside the walk: never its end
            notes.append(f"{name}: not read ({exc}); the walk has no OpenSim {what} reference")
            continue
        outputs.append(out)
        notes.append(f"{name}: OpenSim's {what} of the walk, {out['frame'].nunique() if len(out) else 0} "
                     "frames kept as model outputs 'opensim:<column>' (validation reference 'opensim')")
    if any(len(o) for o in outputs):
        tables["model_outputs"] = pd.concat([o for o in outputs if len(o)], ignore_index=True)
    mot = next((p for p in (path.with_name(path.stem + "_grf.mot"), path.with_suffix(".mot")) if p.exists()), None)
    if mot is not None:
        df = opensim_files.read_mot(mot)
        xml = mot.with_suffix(".xml")
        loads = opensim_files.read_external_loads(xml) if xml.exists() else opensim_files.default_external_loads(list(df.columns))
        if not xml.exists():
            notes.append(f"{mot.name}: no ExternalLoads xml beside it; force columns found by name")
        wrenches = opensim_files.external_wrenches(df, loads, mot.name)
        t = wrenches[0]["time"] if wrenches else np.zeros(0)
        # the trc clock starts at its first Time value: the mot is aligned to it (t0)
        analog_rate = float(1.0 / np.median(np.diff(t))) if len(t) > 1 else 0.0
        plates, fa, fp = [], [], []
        for i, w in enumerate(wrenches, start=1):
            # an ExternalForce is a foot's whole reaction, on no plate surface: no centre, no corners
            # (a surface at the origin would be a floor plate that every foot steps off)
            plates.append({"capture_id": cid, "plate": i, "type": 0, "error": None, "centre_x_m": np.nan,
                           "centre_y_m": np.nan, "centre_z_m": np.nan, "channels": f"{w['name']} -> {w['body']}",
                           "zeroing": "none", "offset_removed_n": 0.0, "applied_to": opensim_files.body_side(w["body"])})
            loaded = np.abs(w["force"][:, 2]) >= opts.fz_min_n
            cop = np.where(loaded[:, None], w["cop"], np.nan)
            ts = w["time"] - t0
            fa.append(c3dtables.wrench_frame(cid, i, {**w, "cop": cop},
                                 {"sample": np.arange(len(ts), dtype=np.int32),
                                  "frame": (np.round(ts * trc.rate) + 1).astype(np.int32), "time_s": ts}))
            interp = lambda a: np.column_stack([np.interp(times, ts, a[:, j], left=np.nan, right=np.nan) for j in range(a.shape[1])])  # noqa: E731
            fi, mi, ci = interp(w["force"]), interp(w["moment"]), interp(w["cop"])
            ci[np.abs(fi[:, 2]) < opts.fz_min_n] = np.nan
            free = np.interp(times, ts, w["free_moment"], left=np.nan, right=np.nan)
            fp.append(c3dtables.wrench_frame(cid, i, {"force": fi, "moment": mi, "cop": ci, "free_moment": free},
                                 {"frame": frames.astype(np.int32), "time_s": times}))
        tables.update({"plates": pd.DataFrame(plates), "force_plates": pd.concat(fa, ignore_index=True) if fa else pd.DataFrame(),
                       "force_plates_point": pd.concat(fp, ignore_index=True) if fp else pd.DataFrame()})
        plate_count = len(wrenches)
    meta = {"format": "trc", "manufacturer": None, "software": "OpenSim TRC", "processor": "", "storage": "text",
            "point_rate_hz": trc.rate, "analog_rate_hz": analog_rate, "frame_count": n, "first_frame": 1,
            "marker_count": k, "analog_count": 0, "plate_count": plate_count,
            "model_output_count": int(tables["model_outputs"]["output"].nunique()) if "model_outputs" in tables else 0,
            "event_count": 0, "vertical_axis": "+Z", "movement_m": c3dtables.movement_extent_m(markers)}
    return meta, tables, notes


def ingest_capture(raw, relpath: str, derived: Path, opts: IngestOptions, force: bool = False,
                   id_results: str | None = None) -> tuple[dict, bool]:
    """Ingest one capture of RAW (a path or an fsspec URL, pipeline.io.rawfs), with OpenSim's
    inverse dynamics of it where an ID setup says it wrote them (``id_results``, a RAW path).
    Returns (its captures row, whether anything was written)."""
    reference = None
    if id_results:
        # a reference beside the walk: never its end, nor the run's
        try:
            text = rawfs.read_text(raw, id_results)
            why = None if text is not None else "not found"
        except (OSError, UnicodeDecodeError) as exc:
            text, why = None, f"not read ({type(exc).__name__}: {exc})"
        reference = (id_results, text, why and f"{id_results}: its InverseDynamicsTool setup's results, {why}; "
                                               "the walk has no OpenSim inverse dynamics reference")
    with rawfs.local(raw, relpath) as path:
        return _ingest_file(path, relpath, derived, opts, force, reference)


def _ingest_file(path: Path, relpath: str, derived: Path, opts: IngestOptions, force: bool,
                 id_results: tuple | None) -> tuple[dict, bool]:
    """Ingest the local file ``path`` (RAW/``relpath``); ``id_results``: (RAW path, its text or
    None, why not read or None) of OpenSim's inverse dynamics of it, or None."""
    ident = path_identity(relpath)
    cid = ident["capture_id"]
    state_path = derived / "state" / "ingest" / f"{cid}.json"
    sha = store.sha256_file(path)
    key = {"sha256": sha, "version": INGEST_VERSION, "options": asdict(opts), "relpath": relpath,
           "beside": {p.name: store.sha256_file(p) for p in _companions(path) if p.exists()}}
    if id_results:
        rel, text, _ = id_results
        key["id_results"] = {rel: None if text is None else hashlib.sha256(text.encode()).hexdigest()}
    old = store.read_json(state_path)
    if not force and old and old.get("key") == key and all((derived / p).exists() for p in old.get("outputs", [])):
        return old["row"], False
    row = {**ident, "relpath": relpath, "sha256": sha, "size_bytes": path.stat().st_size,
           "ingest_version": INGEST_VERSION, "format": path.suffix.lower().lstrip(".")}
    outputs: list[str] = []
    try:
        if path.suffix.lower() == ".c3d":
            meta, tables, notes = _c3d_tables(path, cid, opts, relpath)
        else:
            meta, tables, notes = _trc_tables(path, cid, opts, id_results)
        if meta["frame_count"] < MIN_FRAMES and not named_static(relpath):
            raise C3DError(f"{path.name}: {meta['frame_count']} frame(s), too few for a walk (at least {MIN_FRAMES}: "
                           "a velocity and an acceleration need a frame either side); name a standing trial "
                           "'static' or 'calibration' to use it as one")
        for name in PER_CAPTURE_TABLES:
            df = tables.get(name)
            if df is not None and len(df):
                p = store.write_table(derived, name, ident["dataset"], cid, df)
                outputs.append(p.relative_to(derived).as_posix())
        row.update(meta)
        row.update({"status": "ok", "error": None, "warnings": "; ".join(notes) or None,
                    "kind": _kind(relpath, meta["movement_m"])})
    except (C3DError, opensim_files.OpenSimFileError) as exc:
        row.update({"status": "failed", "error": str(exc), "kind": None})
    except MemoryError:
        row.update({"status": "failed", "error": f"{path.name}: too large to read in memory", "kind": None})
    except Exception as exc:  # noqa: BLE001 - a reader bug on one file must not stop the others
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        row.update({"status": "failed", "kind": None,
                    "error": f"{path.name}: unreadable ({type(exc).__name__}: {exc}) at {Path(tb.filename).name}:{tb.lineno}"})
    if old:
        store.remove_outputs(derived, set(old.get("outputs", [])) - set(outputs))
    store.write_json(state_path, {"key": key, "row": row, "outputs": outputs})
    return row, True


SETUP_NAME = re.compile(r"(setup|scale)", re.IGNORECASE)


def opensim_setups(raw) -> tuple[dict, dict, list[str]]:
    """TRC relpath -> what an OpenSim Scale, IK or ID setup beside it says of its subject
    (``subject_name``; from a ScaleTool ``body_mass_kg``, ``height_m``, ``body_source`` and,
    where the model it wrote lies beside it, ``opensim_model`` (JSON: its RAW path as ``source``
    and ``osim_model.read_model``'s numbers); from an InverseKinematicsTool
    ``ik_marker_weights`` (JSON) and ``ik_weights_source``: captures columns); TRC relpath ->
    the RAW path of an InverseDynamicsTool's results of it (none for a walk two ID setups
    name); and the setups that could not be read, with why."""
    out, results, bad, claims = {}, {}, [], {}
    for rel in rawfs.discover(raw, (".xml",)):
        if not SETUP_NAME.search(rel.rsplit("/", 1)[-1]):
            continue
        try:
            st = opensim_files.read_setup(rawfs.read_text(raw, rel) or "", rel)
        except opensim_files.OpenSimFileError as exc:
            bad.append(str(exc))
            continue
        if not st:
            continue
        folder = rel.rsplit("/", 1)[0] + "/" if "/" in rel else ""
        for trc in st["marker_files"]:
            info = out.setdefault(folder + trc, {})
            if st["subject"] and not info.get("subject_name"):
                info["subject_name"] = st["subject"]
            if st["mass_kg"] or st["height_m"]:
                info.update({"body_mass_kg": st["mass_kg"], "height_m": st["height_m"], "body_source": rel})
            if st["marker_weights"] is not None:
                info["ik_marker_weights"] = json.dumps(st["marker_weights"], sort_keys=True)
                info["ik_weights_source"] = rel
            if st["id_results"]:
                claims.setdefault(folder + trc, []).append(rel)
                results[folder + trc] = posixpath.normpath(folder + st["id_results"])
        if st["tool"] == "ScaleTool" and st["scaled_model"]:
            model = _scaled_model(raw, rel, posixpath.normpath(folder + st["scaled_model"]), bad)
            for trc in st["marker_files"] if model else []:
                out[folder + trc]["opensim_model"] = model
        if st["tool"] == "ScaleTool" and st["scaled_model_outside"]:
            bad.append(f"{rel}: the model it writes, {st['scaled_model_outside']}, lies outside its folder; the fitted "
                       "segments are not compared with it (a setup's outputs are looked for only inside its folder)")
        if st["tool"] == "InverseDynamicsTool" and not st["id_results"]:
            bad.append(f"{rel}: its results lie outside its folder; not read as a walk's reference")
    # two ID setups of one walk: which results are its reference is not ours to guess
    for trc, rels in claims.items():
        if len(rels) > 1:
            bad.append(f"{trc}: InverseDynamicsTool setups {', '.join(rels)} all name this walk; none of their "
                       "results is read as its reference (keep one setup per walk)")
            del results[trc]
    return out, results, bad


def _scaled_model(raw, setup: str, rel: str, bad: list[str]) -> str | None:
    """The model the ScaleTool ``setup`` wrote (``rel``), as captures' ``opensim_model`` JSON;
    None where OpenSim has not written it yet, or it cannot be read (a note in ``bad``)."""
    try:
        text = rawfs.read_text(raw, rel)
        return None if text is None else json.dumps({"source": rel, **osim_model.read_model(text, rel)}, sort_keys=True)
    except (OSError, UnicodeDecodeError, ValueError) as exc:        # OpenSimFileError is a ValueError
        bad.append(f"{setup}: the model it writes cannot be read ({exc}); the fitted segments are not compared with it")
        return None


RAW_RECORD = "state/raw.json"     # the RAW the last ingest read: what sql --out never writes into
HOW_TO_GIVE_RAW = "give the capture folder with --raw DIR (or RAW=DIR with make)"


def captures_in(raw) -> list[str]:
    """The capture files under ``raw`` (relative paths); FileNotFoundError when ``raw`` is not a
    folder, ValueError when it holds none, so that a wrong RAW changes nothing."""
    raw = rawfs.root(raw)
    if not rawfs.is_dir(raw):
        raise FileNotFoundError(f"RAW folder {raw} does not exist; {HOW_TO_GIVE_RAW}")
    rels = rawfs.discover(raw, EXTENSIONS)
    if not rels:
        raise ValueError(f"RAW folder {raw} holds no captures ({', '.join(sorted(EXTENSIONS))}); {HOW_TO_GIVE_RAW}")
    return rels


def recorded_raw(derived: Path) -> str | None:
    """The RAW the last ingest into ``derived`` read."""
    return (store.read_json(Path(derived) / RAW_RECORD) or {}).get("raw")


def run(raw: Path, derived: Path, opts: IngestOptions = IngestOptions(), force: bool = False) -> dict:
    """Ingest every capture under ``raw`` (a folder or an fsspec URL); name each capture's
    subject (pipeline.io.identity); write ``captures``; drop outputs of vanished files."""
    raw, derived = rawfs.root(raw), Path(derived).resolve()
    rels = captures_in(raw)
    if store.read_json(derived / RAW_RECORD) != {"raw": str(raw)}:
        store.write_json(derived / RAW_RECORD, {"raw": str(raw)})
    cfgs, cfg_errors = labconfig.gaitware_configs(raw, [r.split("/")[0] for r in rels if "/" in r])
    # the file that speaks for a capture: its dataset's own gaitware.toml, else RAW's
    scope = lambda rel: rel.split("/")[0] if "/" in rel and rel.split("/")[0] in (cfgs.keys() | cfg_errors.keys()) else ""  # noqa: E731
    blocked = {rel: cfg_errors[scope(rel)] for rel in rels if scope(rel) in cfg_errors}
    todo = [rel for rel in rels if rel not in blocked]
    setups, id_results, bad_setups = opensim_setups(raw)
    results = parallel.run_units("ingest", [(ingest_capture, (raw, rel, derived, opts, force, id_results.get(rel)))
                                            for rel in todo],
                                 failed=lambda res: res[0]["status"] != "ok")
    rows = [row for row, _ in results]
    rows += [{**path_identity(rel), "relpath": rel, "format": rel.rsplit(".", 1)[-1].lower(), "status": "failed",
              "error": err, "kind": None, "ingest_version": INGEST_VERSION} for rel, err in blocked.items()]
    for row in rows:
        for k, v in setups.get(row["relpath"], {}).items():
            if v is not None and (k != "subject_name" or not row.get("subject_name")):
                row[k] = v
    who = identity.assign(rows, cfgs)
    for row in rows:
        ident = who[row["relpath"]]
        row.update({k: v for k, v in ident.items() if k != "subject_label"}, subject_name=ident["subject_label"])
    written = sum(wrote for _, wrote in results)
    written += store.forget(derived, "ingest", {r["capture_id"] for r in rows if r["relpath"] not in blocked})
    columns = [c["name"] for c in schema.contracts()["captures"]["columns"]]
    cap = pd.DataFrame(rows, columns=columns)
    cap_path = store.captures_path(derived)
    # the columns too: a column added to the contract is written without reading a file again
    digest = json.dumps([columns, rows], sort_keys=True, default=str)
    cap_state = derived / "state" / "captures.json"
    if written or not cap_path.exists() or (store.read_json(cap_state) or {}).get("digest") != digest:
        store.write_parquet(cap_path, schema.to_arrow("captures", cap))
        store.write_json(cap_state, {"digest": digest, "pipeline": __version__})
    ok = int((cap["status"] == "ok").sum()) if len(cap) else 0
    return {"captures": len(rows), "ok": ok, "failed": len(rows) - ok, "written": int(written),
            "notes": bad_setups + sorted(set(cfg_errors.values()))}
