"""Stage ``fit``: one digital human per subject, from its static trial.

Reads ``captures``, ``markers``, ``force_plates_point`` and the optional
``RAW/<dataset>/<subject>/subject.toml`` (mass_kg, sex, height_m, marker_set); writes ``subjects``, ``segments``,
``fit_residuals`` and ``DERIVED/models/<subject_id>.urdf``. A subject without a static trial is
fitted on the stillest second of its first dynamic trial (``static_source = quietest``). Body
mass: ``--mass``, else subject.toml, else the file's PROCESSING:Bodymass, else the standing weight on the force
plates, else the subject fails with the reason.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from . import calibration, human, markersets, schema, store
from .calibration import CalibrationError, SubjectInfo
from .markersets import MarkerSetError

FIT_VERSION = "7"
from .human import STANDARD_GRAVITY as G
DEFAULT_SEX = "M"
QUIET_WINDOW_S = 1.0


@dataclass(frozen=True)
class FitOptions:
    mass_kg: float | None = None
    sex: str | None = None
    height_m: float | None = None
    marker_set: str | None = None
    flat_foot: bool | None = None     # Plug-in Gait's "foot flat" static option
    static_shoulders: bool | None = None   # keep the static's shoulder centres (calibration.walking_shoulders)
    table_trunk_com: bool | None = None    # keep de Leva's trunk centre of mass (calibration.standing_trunk_com)


def subject_config(raw, dataset: str, subject: str) -> str | None:
    """The text of ``RAW/<dataset>/<subject>/subject.toml``, the lab's own record, if any (RAW:
    a folder or an fsspec URL)."""
    from . import rawfs
    return rawfs.read_text(raw, f"{dataset}/{subject}/subject.toml") if raw else None


def parse_config(text: str | None, where: str) -> FitOptions:
    """subject.toml keys: mass_kg, sex (F | M), height_m, marker_set, flat_foot, static_shoulders
    and table_trunk_com (true | false)."""
    import tomllib
    if not text:
        return FitOptions()
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{where}: not valid TOML ({exc})") from None
    return FitOptions(mass_kg=d.get("mass_kg"), sex=d.get("sex"), height_m=d.get("height_m"),
                      marker_set=d.get("marker_set"), flat_foot=d.get("flat_foot"),
                      static_shoulders=d.get("static_shoulders"), table_trunk_com=d.get("table_trunk_com"))


def merged(opts: FitOptions, config: FitOptions) -> FitOptions:
    """Command-line options win over the subject's configuration file."""
    return FitOptions(**{k: v if v is not None else getattr(config, k) for k, v in asdict(opts).items()})


def subject_info(row: dict, opts: FitOptions, plates: pd.DataFrame | None = None) -> tuple[SubjectInfo, dict]:
    """What is known of the subject (from the capture's row and options) and where each came from."""
    params = json.loads(row["subject_params"]) if isinstance(row.get("subject_params"), str) else {}
    mm = lambda k: params[k] / 1000.0 if params.get(k) else None  # noqa: E731 - Vicon stores mm
    src = {}
    mass = opts.mass_kg
    src["mass"] = "option"
    if mass is None and _finite(row.get("body_mass_kg")) and row["body_mass_kg"] > 0:
        mass, src["mass"] = float(row["body_mass_kg"]), "file"
    if mass is None:
        mass, src["mass"] = standing_mass_kg(plates), "force_plates"
    if mass is None:
        raise CalibrationError("no body mass: the file has no PROCESSING:Bodymass and no force plate carries a "
                               "steady standing weight; give it with gaitware fit --mass KG")
    sex, src["sex"] = (opts.sex, "option") if opts.sex else (None, None)
    if sex is None:
        code = params.get("GENDER", params.get("SEX"))
        sex, src["sex"] = ({0: "M", 1: "F"}.get(int(code)), "file") if code is not None else (DEFAULT_SEX, "default")
    height = opts.height_m or (row.get("height_m") if _finite(row.get("height_m")) and row["height_m"] > 0 else None)
    src["height"] = "option" if opts.height_m else ("file" if height else "markers")
    widths = {(j, side): mm(f"{side[0].upper()}{j.upper()}WIDTH") for j in ("knee", "ankle", "elbow", "wrist")
              for side in ("left", "right")}
    legs = {"left": row.get("leg_length_left_m"), "right": row.get("leg_length_right_m")}
    sided = lambda name: {s: params[f"{s[0].upper()}{name}"] for s in ("left", "right")  # noqa: E731
                          if params.get(f"{s[0].upper()}{name}")}
    info = SubjectInfo(body_mass_kg=mass, sex=sex, height_m=height,
                       leg_length_m={k: v for k, v in legs.items() if _finite(v) and v > 0},
                       widths_m={k: v for k, v in widths.items() if v},
                       asis_trochanter_m={s: v / 1000.0 for s, v in sided("ASISTROCANTERDISTANCE").items()},
                       inter_asis_m=mm("INTERASISDISTANCE"), thigh_rotation_rad=sided("THIGHROTATION"),
                       flat_foot=bool(opts.flat_foot))
    return info, src


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float, np.floating)) and bool(np.isfinite(v))


def standing_mass_kg(plates: pd.DataFrame | None, max_cv: float = 0.05) -> float | None:
    """Body mass from the summed vertical force of all plates while standing still (N / g);
    None unless the load is steady (coefficient of variation under ``max_cv``) and > 100 N."""
    if plates is None or plates.empty:
        return None
    fz = plates.groupby("frame")["fz_n"].sum(min_count=1).dropna().to_numpy()
    if len(fz) < 3 or np.median(fz) < 100 or np.std(fz) / np.median(fz) > max_cv:
        return None
    return float(np.median(fz) / G)


STANDING_LOAD_TOLERANCE = 0.1      # the plates carry the body's weight to within 10 %: standing on them


def standing_cop(plates: pd.DataFrame | None, frames: np.ndarray, body_mass_kg: float) -> np.ndarray | None:
    """(n, 2) lab centre of pressure of all plates together at ``frames``, NaN where they do not carry
    the body's weight (within STANDING_LOAD_TOLERANCE); None if they never do. ``plates``: the
    ``force_plates_point`` rows of a standing capture."""
    if plates is None or plates.empty:
        return None
    p = plates[plates["frame"].isin(frames)].dropna(subset=["fz_n", "cop_x_m", "cop_y_m"])
    if p.empty:
        return None
    w = p.assign(mx=p["fz_n"] * p["cop_x_m"], my=p["fz_n"] * p["cop_y_m"]).groupby("frame")[["fz_n", "mx", "my"]].sum()
    w = w.reindex(frames)
    standing = (w["fz_n"] - body_mass_kg * G).abs() < STANDING_LOAD_TOLERANCE * body_mass_kg * G
    if not standing.any():
        return None
    cop = np.column_stack([w["mx"] / w["fz_n"], w["my"] / w["fz_n"]])
    cop[~standing.to_numpy()] = np.nan
    return cop


def marker_arrays(markers: pd.DataFrame) -> tuple[dict, np.ndarray]:
    """label -> (frames, 3) metres from the long ``markers`` table; and the frame numbers."""
    frames = np.sort(markers["frame"].unique())
    code, labels = pd.factorize(markers["marker"])
    X = np.full((len(labels), len(frames), 3), np.nan)
    X[code, np.searchsorted(frames, markers["frame"].to_numpy())] = markers[["x_m", "y_m", "z_m"]].to_numpy()
    return {str(lab): X[k] for k, lab in enumerate(labels) if np.isfinite(X[k]).any()}, frames


def quietest_window(arrays: dict, rate_hz: float, seconds: float = QUIET_WINDOW_S) -> slice:
    """The stillest ``seconds`` of a trial: least summed marker speed over a sliding window."""
    X = np.stack(list(arrays.values()), axis=1)                  # frames, markers, 3
    step = np.linalg.norm(np.diff(X, axis=0), axis=-1)
    seen = np.isfinite(step).mean(axis=1)
    # a frame that has lost most markers is not still, it is missing
    ok = np.isfinite(step)
    mean_step = np.where(ok, step, 0.0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1)
    speed = np.where(seen >= 0.8 * seen.max(), mean_step, 1e9)
    n = max(2, int(round(seconds * rate_hz)))
    if len(speed) < n:
        return slice(0, X.shape[0])
    c = np.concatenate([[0.0], np.cumsum(speed)])
    start = int(np.argmin(c[n:] - c[:-n]))
    return slice(start, start + n)


def fit_subject(subject_id: str, row: dict, markers: pd.DataFrame, plates: pd.DataFrame | None,
                opts: FitOptions, quiet: bool = False, walks: list | tuple = ()):
    """(calibration, info sources, frames used, marker set) for one subject's static capture;
    ``walks``: the ``markers`` rows of dynamic captures to place the shoulders on
    (calibration.walking_shoulders; none, or ``opts.static_shoulders``: the static's)."""
    arrays, frames = marker_arrays(markers)
    if not arrays:
        raise CalibrationError("the capture has no marker data")
    if quiet:
        win = quietest_window(arrays, row["point_rate_hz"])
        arrays = {k: v[win] for k, v in arrays.items()}
        frames = frames[win]
        if plates is not None:
            plates = plates[plates["frame"].between(frames[0], frames[-1])]
    present = {k for k, v in arrays.items() if np.isfinite(v).all(axis=1).mean() > 0.5}
    ms = markersets.identify(present, markersets.load(opts.marker_set))
    info, src = subject_info(row, opts, plates)
    cal = calibration.calibrate({k: arrays[k] for k in present}, ms, info, subject_id)
    if walks and not opts.static_shoulders:
        body, shifts = calibration.walking_shoulders(cal.body, ms, [marker_arrays(w)[0] for w in walks])
        cal = replace(cal, body=body, shoulder_shift_m=shifts)
    if not opts.table_trunk_com:
        cal = standing_com(cal, markers[markers["frame"].isin(frames)], frames, plates, row, ms)
    return cal, src, frames, ms


def standing_com(cal, markers: pd.DataFrame, frames: np.ndarray, plates: pd.DataFrame | None, row: dict, ms):
    """The calibration with its trunk's centre of mass placed over the plates' mean centre of
    pressure, where the subject stands on plates in the static's ``frames``
    (calibration.standing_trunk_com); as it was otherwise."""
    cop = standing_cop(plates, frames, cal.body.mass_kg)
    if cop is None:
        return cal
    from . import kinematics
    model = human.build_model(cal.body)
    sol = kinematics.solve_capture(model, markers, row["point_rate_hz"], untracked=kinematics.untracked_labels(ms))
    Q = sol["Q"][np.searchsorted(sol["frames"], frames)]
    body, shift, clamped = calibration.standing_trunk_com(cal.body, model, Q, cop)
    warnings = list(cal.warnings)
    if clamped:
        warnings.append(f"the trunk's centre of mass would move more than {calibration.TRUNK_COM_BOUND:.0%} of its "
                        "length to stand over the plates' centre of pressure: moved that far")
    return replace(cal, body=body, standing_com_shift_m=shift, warnings=warnings)


def _tables(subject_id: str, cal, definition) -> tuple[pd.DataFrame, pd.DataFrame]:
    b = cal.body
    joint_of = {j.child: j.name for j in definition.joints.values()}
    seg_rows = []
    for name, s in b.segments.items():
        p = b.placements.get(joint_of.get(name), np.zeros(3))
        seg_rows.append({"subject_id": subject_id, "segment": name, "length_m": s.length_m,
                         "length_source": s.length_source, "mass_kg": s.mass_kg,
                         "com_x_m": s.com_m[0], "com_y_m": s.com_m[1], "com_z_m": s.com_m[2],
                         "ixx_kgm2": s.inertia_kgm2[0], "iyy_kgm2": s.inertia_kgm2[1], "izz_kgm2": s.inertia_kgm2[2],
                         "joint": joint_of.get(name, "root_joint"), "masses": "de_leva",
                         "joint_x_m": p[0], "joint_y_m": p[1], "joint_z_m": p[2]})
    res_rows = [{"subject_id": subject_id, "marker": r["marker"], "segment": r["segment"],
                 "offset_x_m": r["offset"][0], "offset_y_m": r["offset"][1], "offset_z_m": r["offset"][2],
                 "rms_m": r["rms_m"], "max_m": r["max_m"]} for r in cal.residuals]
    return pd.DataFrame(seg_rows), pd.DataFrame(res_rows)


def schema_digest() -> str:
    """What the body is built from besides the capture: the definition, marker sets, de Leva."""
    import hashlib
    root = Path(__file__).resolve().parents[1] / "schema"
    h = hashlib.sha256()
    for p in [root / "digital_human.toml", root / "anthropometry" / "de_leva_1996.tsv",
              *sorted((root / "markersets").glob("*.toml"))]:
        h.update(p.read_bytes())
    return h.hexdigest()


def choose_static(caps: pd.DataFrame) -> tuple[dict, str]:
    """The subject's static trial (most frames among those named or measured static), else
    its first dynamic trial to be searched for a quiet second."""
    statics = caps[caps["kind"] == "static"].sort_values(["frame_count", "trial"], ascending=[False, True])
    if len(statics):
        return statics.iloc[0].to_dict(), "static"
    return caps.sort_values("trial").iloc[0].to_dict(), "quietest"


def fit_one(derived: Path, subject_id: str, caps: pd.DataFrame, opts: FitOptions, force: bool = False,
            raw: Path | None = None) -> tuple[dict, bool]:
    """Fit one subject and write its rows and URDF; skip when its inputs are unchanged."""
    row, how = choose_static(caps)
    dataset, cid = row["dataset"], row["capture_id"]
    config = subject_config(raw, dataset, row["subject"])
    # the walk the shoulders are placed on (calibration.walking_shoulders): the subject's first
    # dynamic capture, so that a new or changed walk other than it refits nothing
    walks = caps[(caps["capture_id"] != cid) & (caps["kind"] != "static")].sort_values("capture_id").head(1)
    state_path = derived / "state" / "fit" / f"{store.safe_name(subject_id)}.json"
    key = {"capture": cid, "sha256": row["sha256"], "version": FIT_VERSION, "options": asdict(opts),
           "config": config, "schema": schema_digest(),
           "walk": [[c, h] for c, h in zip(walks["capture_id"], walks["sha256"])]}
    old = store.read_json(state_path)
    if not force and old and old.get("key") == key and all((derived / p).exists() for p in old.get("outputs", [])):
        return old["row"], False
    out = {"subject_id": subject_id, "dataset": dataset, "subject": row["subject"], "static_capture": cid,
           "static_source": how, "fit_version": FIT_VERSION}
    outputs: list[str] = []
    try:
        opts = merged(opts, parse_config(config, f"{dataset}/{row['subject']}/subject.toml"))
        from .stage import read
        markers = read(derived, "markers", dataset, cid)
        if markers is None:
            raise CalibrationError("the capture has no marker data")
        walk_markers = [m for m in (read(derived, "markers", dataset, w) for w in walks["capture_id"]) if m is not None]
        cal, src, frames, ms = fit_subject(subject_id, row, markers, read(derived, "force_plates_point", dataset, cid),
                                           opts, quiet=how == "quietest", walks=walk_markers)
        definition = human.load_definition()
        model = human.build_model(cal.body, definition=definition)
        urdf = derived / "models" / f"{store.safe_name(subject_id)}.urdf"
        store.write_text(urdf, human.to_urdf(cal.body, definition))
        outputs.append(urdf.relative_to(derived).as_posix())
        seg, res = _tables(subject_id, cal, definition)
        for name, df in (("segments", seg), ("fit_residuals", res)):
            outputs.append(store.write_table(derived, name, dataset, store.safe_name(subject_id), df)
                           .relative_to(derived).as_posix())
        b = cal.body
        shift_mm = {side: 1e3 * float(np.linalg.norm(d)) for side, d in cal.shoulder_shift_m.items()}
        out.update({"status": "ok", "error": None, "sex": b.sex, "sex_source": src["sex"], "mass_kg": b.mass_kg,
                    "mass_source": src["mass"], "height_m": b.height_m, "height_source": src["height"],
                    "static_first_frame": int(frames[0]), "static_frames": len(frames), "marker_set": ms.name,
                    "leg_length_left_m": cal.leg_length_m["left"], "leg_length_right_m": cal.leg_length_m["right"],
                    "model_mass_kg": human.total_mass(model), "model_path": outputs[0],
                    "shoulder_shift_left_mm": shift_mm.get("left"), "shoulder_shift_right_mm": shift_mm.get("right"),
                    "standing_com_shift_mm": None if cal.standing_com_shift_m is None
                    else 1e3 * float(np.linalg.norm(cal.standing_com_shift_m)),
                    "warnings": "; ".join(cal.warnings) or None})
    except (CalibrationError, MarkerSetError) as exc:
        out.update({"status": "failed", "error": f"{row['relpath']}: {exc}"})
    if old:
        store.remove_outputs(derived, set(old.get("outputs", [])) - set(outputs))
    store.write_json(state_path, {"key": key, "row": out, "outputs": outputs})
    return out, True


def run(derived: Path, opts: FitOptions = FitOptions(), force: bool = False, raw: Path | None = None) -> dict:
    """Fit every subject with an ingested capture; write ``subjects``. ``raw`` is where the
    optional per-subject ``subject.toml`` files live."""
    derived = Path(derived).resolve()
    cap_path = derived / "tables" / "captures" / "captures.parquet"
    if not cap_path.exists():
        raise FileNotFoundError(f"{cap_path} is missing; run gaitware ingest first")
    caps = pd.read_parquet(cap_path)
    caps = caps[caps["status"] == "ok"]
    groups = {f"{d}.{s}": g for (d, s), g in caps.groupby(["dataset", "subject"], sort=True)}
    rows, written, t0 = [], 0, time.monotonic()
    for i, (sid, g) in enumerate(groups.items(), start=1):
        row, wrote = fit_one(derived, sid, g, opts, force, raw)
        rows.append(row)
        written += wrote
        print(f"[fit] {i}/{len(groups)} subjects, {sum(r['status'] != 'ok' for r in rows)} failed, "
              f"{time.monotonic() - t0:.1f}s", file=sys.stderr, flush=True)
    state_dir = derived / "state" / "fit"
    if state_dir.exists():
        for sp in state_dir.glob("*.json"):
            st = store.read_json(sp) or {}
            if st.get("row", {}).get("subject_id") not in groups:
                store.remove_outputs(derived, st.get("outputs", []))
                sp.unlink()
                written += 1
    cols = [c["name"] for c in schema.contracts()["subjects"]["columns"]]
    df = pd.DataFrame(rows, columns=cols)
    for dataset, part in df.groupby("dataset"):
        path = derived / "tables" / "subjects" / f"dataset={store.safe_name(dataset)}" / "subjects.parquet"
        if written or not path.exists():
            store.write_parquet(path, schema.to_arrow("subjects", part))
    ok = int((df["status"] == "ok").sum()) if len(df) else 0
    return {"subjects": len(df), "ok": ok, "failed": len(df) - ok, "written": int(written)}
