"""Stage ``fit``: one digital human per subject (``captures.subject_id``), from its static trial.

Reads ``captures``, ``markers``, ``force_plates_point`` and the lab's records in RAW
(pipeline.io.labconfig: the subject folder's ``subject.toml``, gaitware.toml's ``[subjects.NAME]``,
``markers.toml`` aliases); writes ``subjects``, ``segments``, ``fit_residuals``,
``static_choice``, ``DERIVED/models/<subject_id>.urdf`` and, where OpenSim's ScaleTool wrote a
model of the subject (``captures.opensim_model``), ``validation`` rows of the segments against it. The static is the standing trial
with most frames among those that fit a marker set; a stray file (an export, another program's
output) is passed over with its reason in ``static_choice``. A subject without such a static is
fitted on the stillest second of its first dynamic trial that fits one (``static_source =
quietest``). Body mass, in this order: ``--mass SUBJECT_ID=KG``, subject.toml, gaitware.toml,
the files (PROCESSING:Bodymass, an OpenSim ScaleTool's mass), a global ``--mass KG``, the standing
weight on the force plates; else the subject fails with the reason. ``--override`` puts the
global value first. Height and sex likewise (then the markers, the default). A value of 0 or
less is missing, never a mass.
"""
from __future__ import annotations

import functools
import json
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path, PurePosixPath

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import human, markersets, ranges
from pipeline.body.human import STANDARD_GRAVITY as G
from pipeline.body.markersets import MarkerSetError
from pipeline.core import calibration, scaled_model
from pipeline.core.calibration import CalibrationError, SubjectInfo
from pipeline.io import labconfig, resources
from pipeline.stages.runner import Stage
from pipeline.store import schema

FIT_VERSION = "13"
STAGE = Stage("fit", FIT_VERSION, reads=("captures", "markers", "force_plates_point"),
              writes=("subjects", "static_choice", "segments", "fit_residuals", "validation"))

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
    subjects: tuple = ()               # ((subject_id or name, field, value), ...): --mass SUBJECT=KG and the like
    override: bool = False             # the global mass_kg, sex, height_m win over a subject's own

    def for_subject(self, names: set) -> tuple[FitOptions, FitOptions]:
        """(the options given for the subject known by ``names``, the global body values that
        only fill what the subject's records and files leave out); with ``override`` the
        global values are given outright."""
        glob = {f: getattr(self, f) for f in BODY_FIELDS if getattr(self, f) is not None}
        own = {f: v for who, f, v in self.subjects if who in names}
        base = replace(self, subjects=(), override=False, **dict.fromkeys(BODY_FIELDS))
        if self.override:
            return replace(base, **(glob | own)), FitOptions()
        return replace(base, **own), FitOptions(**glob)


BODY_FIELDS = ("mass_kg", "sex", "height_m")


def check_options(opts: FitOptions, where: str) -> FitOptions:
    """``opts`` if every value is one a body can have; else a CalibrationError naming ``where``
    (the command line, a subject.toml) and the value."""
    for field in ("mass_kg", "height_m"):
        value = getattr(opts, field)
        if value is not None and (why := ranges.problem(field, value)):
            raise CalibrationError(f"{where}: {field} {why}; leave it out to take the files' (or the plates' or "
                                   "the markers')")
    if opts.sex is not None and opts.sex not in ("F", "M"):
        raise CalibrationError(f"{where}: sex {opts.sex!r} is not F or M")
    for who, field, value in opts.subjects:
        if field not in BODY_FIELDS:
            raise CalibrationError(f"{where}: {field!r} is not given per subject (only {', '.join(BODY_FIELDS)})")
        check_options(FitOptions(**{field: value}), f"{where} ({who})")
    return opts


def check_subjects(opts: FitOptions, subjects: pd.DataFrame) -> None:
    """Refuse per-subject values for a subject the captures do not hold, or for a name that
    several subjects go by (``subjects``: subject_id, subject_name)."""
    for who in dict.fromkeys(w for w, _, _ in opts.subjects):
        if who in set(subjects["subject_id"]):
            continue
        ids = sorted(set(subjects.loc[subjects["subject_name"] == who, "subject_id"]))
        if len(ids) > 1:
            raise CalibrationError(f"the command line: {len(ids)} subjects are named {who!r} ({', '.join(ids)}); "
                                   "give the subject_id")
        if not ids:
            known = ", ".join(sorted(set(subjects["subject_id"]))[:8])
            raise CalibrationError(f"the command line: no subject {who!r} (subject_id or name; the subjects are "
                                   f"{known or 'none'}: gaitware sql \"SELECT DISTINCT subject_id, subject_name FROM captures\")")


def parse_config(text: str | dict | None, where: str) -> FitOptions:
    """A subject's record (subject.toml's text, or gaitware.toml's ``[subjects.NAME]`` table):
    mass_kg, sex (F | M), height_m, marker_set, flat_foot, static_shoulders and table_trunk_com
    (true | false)."""
    import tomllib
    if not text:
        return FitOptions()
    try:
        d = tomllib.loads(text) if isinstance(text, str) else text
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{where}: not valid TOML ({exc})") from None
    known = set(FitOptions.__dataclass_fields__) - {"subjects", "override"}     # the command line's alone
    unknown = sorted(set(d) - known)
    if unknown:
        raise CalibrationError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    return check_options(FitOptions(**d), where)


def layered(layers: list[tuple[str, FitOptions]]) -> tuple[FitOptions, dict]:
    """Each option from the first layer that gives it (the command line first, then the lab's
    records), and field -> the name of the layer it came from."""
    values, sources = {}, {}
    for name, layer in layers:
        for k, v in asdict(layer).items():
            if v is not None and k not in values:
                values[k], sources[k] = v, name
    return FitOptions(**values), sources


def _file_source(row: dict) -> str:
    """How the subjects table names a body value read from a capture's row."""
    return "opensim_scale" if str(row.get("body_source") or "").lower().endswith(".xml") else "file"


def subject_info(row: dict, opts: FitOptions, plates: pd.DataFrame | None = None,
                 sources: dict | None = None, fallback: FitOptions = FitOptions()) -> tuple[SubjectInfo, dict]:
    """What is known of the subject (from the options, the capture's row, then ``fallback``'s
    body values) and where each came from; ``sources``: option field -> where it was given
    (pipeline.stages.fit.layered; default "option")."""
    params = json.loads(row["subject_params"]) if isinstance(row.get("subject_params"), str) else {}
    mm = lambda k: params[k] / 1000.0 if params.get(k) else None  # noqa: E731 - Vicon stores mm
    given = lambda k: (sources or {}).get(k, "option")  # noqa: E731
    src = {}
    mass = opts.mass_kg
    src["mass"] = given("mass_kg")
    if mass is None and _finite(row.get("body_mass_kg")) and row["body_mass_kg"] > 0:
        mass, src["mass"] = float(row["body_mass_kg"]), _file_source(row)
    if mass is None and fallback.mass_kg is not None:
        mass, src["mass"] = fallback.mass_kg, "option"
    if mass is None:
        mass, src["mass"] = standing_mass_kg(plates), "force_plates"
    if mass is None:
        raise CalibrationError("no body mass: no file gives it (PROCESSING:Bodymass, an OpenSim Scale setup) "
                               "and no force plate carries a steady standing weight; give it in the subject's "
                               "subject.toml (mass_kg = ...), gaitware.toml ([subjects.NAME]) or with "
                               "gaitware fit --mass SUBJECT_ID=KG")
    sex, src["sex"] = (opts.sex, given("sex")) if opts.sex else (None, None)
    code = params.get("GENDER", params.get("SEX"))
    if sex is None and code is not None:
        sex, src["sex"] = {0: "M", 1: "F"}.get(int(code)), "file"
    if sex is None:
        sex, src["sex"] = (fallback.sex, "option") if fallback.sex else (DEFAULT_SEX, "default")
    height = opts.height_m or (row.get("height_m") if _finite(row.get("height_m")) and row["height_m"] > 0 else None)
    src["height"] = given("height_m") if opts.height_m else (_file_source(row) if height else None)
    if height is None and fallback.height_m is not None:
        height, src["height"] = fallback.height_m, "option"
    src["height"] = src["height"] or "markers"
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
                opts: FitOptions, quiet: bool = False, walks: list | tuple = (), aliases: dict | None = None,
                sources: dict | None = None, fallback: FitOptions = FitOptions()):
    """(calibration, info sources, frames used, marker set) for one subject's static capture;
    ``walks``: the ``markers`` rows of dynamic captures to place the shoulders on
    (calibration.walking_shoulders; none, or ``opts.static_shoulders``: the static's);
    ``aliases``: the lab's marker names (markers.toml); ``sources``: where each option was given;
    ``fallback``: body values that only fill what the options and the files leave out."""
    arrays, frames = markersets.marker_arrays(markers)
    if not arrays:
        raise CalibrationError("the capture has no marker data")
    if quiet:
        win = quietest_window(arrays, row["point_rate_hz"])
        arrays = {k: v[win] for k, v in arrays.items()}
        frames = frames[win]
        if plates is not None:
            plates = plates[plates["frame"].between(frames[0], frames[-1])]
    static = markers[markers["frame"].isin(frames)]
    present = markersets.present_labels(static) & set(arrays)
    ms, rename = markersets.identify(present, markersets.load(opts.marker_set), aliases)
    arrays = markersets.rename_arrays({k: arrays[k] for k in present}, rename)
    info, src = subject_info(row, opts, plates, sources, fallback)
    cal = calibration.calibrate(arrays, ms, info, subject_id)
    if walks and not opts.static_shoulders:
        trials = [markersets.marker_arrays(w, ms.match(w["marker"].unique(), aliases))[0] for w in walks]
        body, shifts = calibration.walking_shoulders(cal.body, ms, trials)
        cal = replace(cal, body=body, shoulder_shift_m=shifts)
    if not opts.table_trunk_com:
        cal = standing_com(cal, static.assign(marker=static["marker"].replace(rename)), frames, plates, row, ms)
    return cal, src, frames, ms


def standing_com(cal, markers: pd.DataFrame, frames: np.ndarray, plates: pd.DataFrame | None, row: dict, ms):
    """The calibration with its trunk's centre of mass placed over the plates' mean centre of
    pressure, where the subject stands on plates in the static's ``frames``
    (calibration.standing_trunk_com); as it was otherwise."""
    cop = standing_cop(plates, frames, cal.body.mass_kg)
    if cop is None:
        return cal
    from pipeline.core import joint_angles
    model = human.build_model(cal.body)
    sol = joint_angles.solve_capture(model, markers, row["point_rate_hz"], untracked=joint_angles.untracked_labels(ms))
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


@functools.cache
def schema_digest() -> str:
    """What the body is built from besides the capture: the definition, marker sets, de Leva."""
    import hashlib
    root = resources.schema_dir()
    h = hashlib.sha256()
    for p in [root / "digital_human.toml", root / "anthropometry" / "de_leva_1996.tsv",
              *sorted((root / "markersets").glob("*.toml"))]:
        h.update(p.read_bytes())
    return h.hexdigest()


def choose_static(caps: pd.DataFrame, markers_of, sets: dict, aliases: dict | None = None):
    """(the subject's static row, static | quietest, [static_choice rows]): the standing trial
    with most frames among those whose labels fit a marker set, else the first dynamic trial
    that fits one, to be searched for a quiet
    second (``markers_of(row)``: the capture's ``markers`` rows).
    Captures passed over are listed with why; with none that fits, a MarkerSetError names the
    closest set for the first candidate."""
    statics = caps[caps["kind"] == "static"].sort_values(["frame_count", "trial"], ascending=[False, True])
    walks = caps[caps["kind"] != "static"].sort_values("trial")
    rows, first_error = [], None
    for how, pool in (("static", statics), ("quietest", walks)):
        for r in pool.to_dict("records"):
            try:
                # a walk's stillest second is found later: here, every label it shows at all
                ms, _ = markersets.identify(markersets.present_labels(markers_of(r), 0.5 if how == "static" else 0.0), sets, aliases)
            except MarkerSetError as exc:
                first_error = first_error or exc
                if how == "static":
                    rows.append({"capture_id": r["capture_id"], "chosen": False, "marker_set": None,
                                 "reason": f"not used as the static: {exc}"})
                continue
            rows.append({"capture_id": r["capture_id"], "chosen": True, "marker_set": ms.name, "reason":
                         "the standing trial with most frames that fits a marker set" if how == "static" else
                         "no standing trial fits a marker set: its stillest second"})
            listed = {x["capture_id"] for x in rows}
            rows += [{"capture_id": o, "chosen": False, "marker_set": None,
                      "reason": f"another standing trial ({r['capture_id']}) has more frames"}
                     for o in statics["capture_id"] if o not in listed]
            return r, how, rows
    raise first_error or CalibrationError("the subject has no capture")


def _markers_reader(derived: Path):
    """row -> its capture's ``markers`` rows (None without any), each read once."""
    from pipeline.store import read
    cache = {}

    def markers_of(row: dict):
        if row["capture_id"] not in cache:
            cache[row["capture_id"]] = read(derived, "markers", row["dataset"], row["capture_id"])
        return cache[row["capture_id"]]
    return markers_of


def _mass_row(row: dict, caps: pd.DataFrame) -> dict:
    """The static's row, with the body mass and height of the subject's other captures where
    the static's file gives none (an OpenSim Scale setup names one TRC; Vicon may write the
    subject's mass into the walks only)."""
    out = dict(row)
    for col in ("body_mass_kg", "height_m"):
        if _finite(out.get(col)) and out[col] > 0:
            continue
        vals = caps[caps[col].notna() & (caps[col] > 0)] if col in caps else caps.iloc[:0]
        if len(vals):
            out[col] = float(vals[col].median())
            out["body_source"] = vals["body_source"].iloc[0]
    return out


def fit_one(derived: Path, subject_id: str, caps: pd.DataFrame, opts: FitOptions, force: bool = False,  # noqa: PLR0915 - one subject's fit and its outputs
            raw: Path | None = None, configs: dict | None = None) -> tuple[dict, bool]:
    """Fit one subject and write its rows and URDF; skip when its inputs are unchanged.
    ``configs``: the gaitware.toml files (labconfig.gaitware_configs)."""
    caps = caps.sort_values("capture_id")
    first = caps.iloc[0].to_dict()
    text = lambda v: v if isinstance(v, str) else None  # noqa: E731 - NULL reads back as NaN
    dataset, folder, name = first["dataset"], text(first.get("subject_folder")) or "", text(first.get("subject_name"))
    out = {"subject_id": subject_id, "dataset": dataset, "subject_name": name, "folder": folder,
           "identity_source": first.get("identity_source"), "fit_version": FIT_VERSION}
    state_path = derived / "state" / "fit" / f"{store.safe_name(subject_id)}.json"
    old = store.read_json(state_path)
    # a folder's subject.toml is the record of the subject that keeps the folder's id (not of
    # the others its files name, nor of an export beside them)
    owns = first.get("identity_source") == "mapping" or subject_id == store.safe_name(folder.replace("/", ".") or "default")
    config, config_path = labconfig.subject_toml(raw, folder) if folder and owns else (None, "")
    record, record_path, record_name = labconfig.subject_record(configs or {}, dataset,
                                                                [name, subject_id, PurePosixPath(folder).name])
    outputs: list[str] = []
    try:
        aliases = labconfig.marker_aliases(raw, folder)
    except labconfig.LabConfigError as exc:
        aliases, alias_error = None, str(exc)
    else:
        alias_error = None
    # a walk other than the first refits nothing, unless the body came from a walk's quiet second
    fitted_on = (old or {}).get("row", {}).get("static_source")
    given, fallback = opts.for_subject({subject_id, name})
    key = _fit_key(caps, (given, fallback), config, record, aliases or alias_error, [name, folder],
                   walks=fitted_on != "static")
    if not force and old and old.get("key") == key and all((derived / p).exists() for p in old.get("outputs", [])):
        return old["row"], False
    try:
        if alias_error:
            raise labconfig.LabConfigError(alias_error)
        layers = [("option", given), ("subject.toml", parse_config(config, config_path))]
        if record:
            layers.append(("gaitware.toml", parse_config(record, f"{record_path} [subjects.{record_name}]")))
        merged_opts, sources = layered(layers)
        sets = markersets.load(merged_opts.marker_set)
        markers_of = _markers_reader(derived)
        row, how, choice = choose_static(caps, markers_of, sets, aliases)
        outputs.append(store.write_table(derived, "static_choice", dataset, store.safe_name(subject_id),
                                         pd.DataFrame(choice).assign(subject_id=subject_id)).relative_to(derived).as_posix())
        row = _mass_row(row, caps)
        cid = row["capture_id"]
        out.update({"static_capture": cid, "static_source": how})
        from pipeline.store import read
        markers = markers_of(row)
        if markers is None:
            raise CalibrationError("the capture has no marker data")
        # the walk the shoulders are placed on (calibration.walking_shoulders): the subject's first
        # dynamic capture
        walks = caps[(caps["capture_id"] != cid) & (caps["kind"] != "static")].head(1)
        walk_markers = [m for m in map(markers_of, walks.to_dict("records")) if m is not None]
        # the set the static was chosen by (the only one fit_subject tries again)
        chosen = replace(merged_opts, marker_set=next(c["marker_set"] for c in choice if c["chosen"]))
        cal, src, frames, ms = fit_subject(subject_id, row, markers, read(derived, "force_plates_point", dataset, cid),
                                           chosen, quiet=how == "quietest", walks=walk_markers,
                                           aliases=aliases, sources=sources, fallback=fallback)
        definition = human.load_definition()
        model = human.build_model(cal.body, definition=definition)
        urdf = derived / "models" / f"{store.safe_name(subject_id)}.urdf"
        store.write_text(urdf, human.to_urdf(cal.body, definition))
        outputs.insert(0, urdf.relative_to(derived).as_posix())
        seg, res = _tables(subject_id, cal, definition)
        for tname, df in (("segments", seg), ("fit_residuals", res)):
            outputs.append(store.write_table(derived, tname, dataset, store.safe_name(subject_id), df)
                           .relative_to(derived).as_posix())
        opensim, notes = opensim_comparison(cid, row, caps, seg, res)
        if len(opensim):
            # beside the kinematics and dynamics stages' rows: one `validation` table
            outputs.append(store.write_table(derived, "validation", dataset, f"{store.safe_name(cid)}.model",
                                             opensim).relative_to(derived).as_posix())
        cal.warnings.extend(notes)
        b = cal.body
        shift_mm = {side: 1e3 * float(np.linalg.norm(d)) for side, d in cal.shoulder_shift_m.items()}
        out.update({"status": "ok", "error": None, "sex": b.sex, "sex_source": src["sex"], "mass_kg": b.mass_kg,
                    "mass_source": src["mass"], "height_m": b.height_m, "height_source": src["height"],
                    "static_first_frame": int(frames[0]), "static_frames": len(frames), "marker_set": ms.name,
                    "marker_aliases": json.dumps(aliases, sort_keys=True) if aliases else None,
                    "leg_length_left_m": cal.leg_length_m["left"], "leg_length_right_m": cal.leg_length_m["right"],
                    "model_mass_kg": human.total_mass(model), "model_path": outputs[0],
                    "shoulder_shift_left_mm": shift_mm.get("left"), "shoulder_shift_right_mm": shift_mm.get("right"),
                    "standing_com_shift_mm": None if cal.standing_com_shift_m is None
                    else 1e3 * float(np.linalg.norm(cal.standing_com_shift_m)),
                    "warnings": "; ".join(cal.warnings) or None})
    except (CalibrationError, MarkerSetError, labconfig.LabConfigError) as exc:
        where = out.get("static_capture") and caps.set_index("capture_id").loc[out["static_capture"], "relpath"]
        out.update({"status": "failed", "error": f"{where or folder or dataset}: {exc}"})
    key = _fit_key(caps, (given, fallback), config, record, aliases or alias_error, [name, folder],
                   walks=out.get("static_source") != "static")
    if old:
        store.remove_outputs(derived, set(old.get("outputs", [])) - set(outputs))
    store.write_json(state_path, {"key": key, "row": out, "outputs": outputs})
    return out, True


def opensim_comparison(cid: str, row: dict, caps: pd.DataFrame, seg: pd.DataFrame, res: pd.DataFrame):
    """``validation`` rows of the fitted segments against the model OpenSim's ScaleTool wrote of
    the subject (captures' ``opensim_model``: the static's, else another capture's), and what
    could not be compared; none without one."""
    found = [v for v in [row.get("opensim_model"), *caps.get("opensim_model", pd.Series(dtype=object))]
             if isinstance(v, str)]
    if not found:
        return pd.DataFrame(), []
    model = json.loads(found[0])
    try:
        return scaled_model.segment_validation(cid, seg, res, model, model["source"])
    except (ValueError, KeyError, TypeError) as exc:      # numpy's LinAlgError is a ValueError
        return pd.DataFrame(), [f"{model.get('source')}: not compared with the fitted segments ({type(exc).__name__}: {exc})"]


def _fit_key(caps: pd.DataFrame, opts: tuple, config, record, aliases, identity: list, walks: bool) -> dict:
    """What a subject's fit is made from: the options and the lab's records, the body's
    definition, each standing trial's content, what every capture's file says of the body (the
    mass may come from a walk), the first walk (the shoulders'), and every walk's content when
    the body came (or may come) from a walk."""
    cols = [c for c in ("capture_id", "sha256", "ingest_version", "kind", "frame_count") if c in caps]
    body = [c for c in ("capture_id", "body_mass_kg", "height_m", "body_source", "opensim_model") if c in caps]
    static = caps["kind"] == "static"
    return store.as_json({"version": FIT_VERSION, "options": [asdict(o) for o in opts], "config": config, "record": record,
                          "aliases": aliases, "schema": schema_digest(), "identity": identity,
                          "statics": caps.loc[static, cols].to_dict("records"),
                          "bodies": caps[body].to_dict("records"),
                          "walks": caps.loc[~static, cols].to_dict("records") if walks else
                          caps.loc[~static, cols].head(1).to_dict("records")})


def run(derived: Path, opts: FitOptions = FitOptions(), force: bool = False, raw: Path | None = None) -> dict:
    """Fit every subject with an ingested capture; write ``subjects``. ``raw`` is where the lab's
    records (subject.toml, gaitware.toml, markers.toml) live. Options that no body can have
    are refused before anything is written."""
    check_options(opts, "the command line")
    derived = Path(derived).resolve()
    cap_path = store.captures_path(derived)
    if not cap_path.exists():
        raise FileNotFoundError(f"{cap_path} is missing; run gaitware ingest first")
    caps = store.read_file(cap_path)
    caps = caps[caps["status"] == "ok"]
    check_subjects(opts, caps)
    configs = labconfig.gaitware_configs(raw, caps["dataset"].unique())[0] if raw else {}
    groups = {sid: g for sid, g in caps.groupby("subject_id", sort=True)}
    rows, written, t0 = [], 0, time.monotonic()
    for i, (sid, g) in enumerate(groups.items(), start=1):
        row, wrote = fit_one(derived, sid, g, opts, force, raw, configs)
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
    folder = store.table_dir(derived, "subjects")
    for dataset, part in df.groupby("dataset"):
        path = folder / f"dataset={store.safe_name(dataset)}" / "subjects.parquet"
        if written or not path.exists():
            store.write_parquet(path, schema.to_arrow("subjects", part))
    for stale in folder.glob("dataset=*/subjects.parquet") if folder.exists() else []:
        if stale.parent.name.split("=", 1)[1] not in {store.safe_name(d) for d in df["dataset"]}:
            stale.unlink()
    ok = int((df["status"] == "ok").sum()) if len(df) else 0
    return {"subjects": len(df), "ok": ok, "failed": len(df) - ok, "written": int(written)}
