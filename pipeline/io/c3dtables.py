"""A read C3D file as the rows of the ingest tables (markers, model outputs, plates, events).

Pure: takes a :class:`pipeline.c3dfile.C3DFile`, returns DataFrames. Time convention: the
C3D frame number ``frame`` counts from 1 at the start of the capture (a trimmed file starts
at its FIRST_FRAME); ``time_s = (frame - 1) / point_rate``, the clock of the C3D EVENT group.
"""
from __future__ import annotations

import json

import numpy as np
import pandas as pd

from pipeline.io import forceplate
from pipeline.io.c3dfile import C3DFile
from pipeline.io.units import length_factor, moment_length_factor

MODEL_OUTPUT_GROUPS = {"ANGLES": "angle", "FORCES": "force", "MOMENTS": "moment", "POWERS": "power",
                       "SCALARS": "scalar", "REACTIONS": "reaction"}


def unique_labels(labels: list[str], notes: list[str]) -> list[str]:
    """Make labels unique (``X``, ``X_2``, ...), noting the duplicates."""
    seen: dict[str, int] = {}
    out = []
    dup = set()
    for lab in labels:
        lab = lab.strip() or "unlabelled"
        if lab in seen:
            seen[lab] += 1
            dup.add(lab)
            out.append(f"{lab}_{seen[lab]}")
        else:
            seen[lab] = 1
            out.append(lab)
    if dup:
        notes.append("duplicated point labels renamed with _2, _3: " + ", ".join(sorted(dup)[:10]))
    return out


def strip_prefixes(labels: list[str], notes: list[str]) -> tuple[list[str], str | None]:
    """Labels without Vicon's subject prefix (``Subject:LASI`` -> ``LASI``), and the subject the
    prefixes name. Where several subjects' prefixes stand (a person and an object, or two
    people), only the one with most labels is stripped: the others keep theirs, so that no
    marker of another subject takes a label of this one's."""
    counts: dict[str, int] = {}
    for lab in labels:
        if ":" in lab and lab.split(":", 1)[0].strip() and lab.split(":", 1)[1].strip():
            counts[lab.split(":", 1)[0].strip()] = counts.get(lab.split(":", 1)[0].strip(), 0) + 1
    if not counts:
        return labels, None
    main = max(sorted(counts), key=lambda k: counts[k])
    out = [lab.split(":", 1)[1].strip() if ":" in lab and lab.split(":", 1)[0].strip() == main else lab
           for lab in labels]
    others = ", ".join(f"'{k}:' ({counts[k]})" for k in sorted(counts, key=lambda k: -counts[k]) if k != main)
    notes.append(f"subject prefix '{main}:' stripped from {counts[main]} point labels"
                 + (f"; the capture is taken as {main}'s, the labels of {others} keep their prefix" if others else ""))
    return out, main


def model_output_kinds(f: C3DFile) -> dict[str, tuple[str, str]]:
    """label -> (kind, unit) for points that are a vendor model's outputs (POINT:ANGLES, ...)."""
    kinds: dict[str, tuple[str, str]] = {}
    for group, kind in MODEL_OUTPUT_GROUPS.items():
        unit = (f.strings("POINT", kind.upper() + "_UNITS") or [""])[0]
        for lab in f.strings("POINT", group):
            if lab:
                kinds[lab] = (kind, unit)
    return kinds


def point_tables(f: C3DFile, capture_id: str, notes: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(markers, model_outputs) in long format; markers in metres, model outputs as declared;
    labels without their subject prefix (strip_prefixes)."""
    kinds = model_output_kinds(f)
    stripped, _ = strip_prefixes(f.point_labels, notes)
    of = lambda orig, bare: kinds.get(orig) or kinds.get(bare)  # noqa: E731 - POINT:ANGLES may list either
    is_output = [of(o, b) is not None for o, b in zip(f.point_labels, stripped)]
    labels = unique_labels(stripped, notes)
    kinds = {lab: of(o, b) for lab, o, b in zip(labels, f.point_labels, stripped) if of(o, b)}
    n_frames = f.n_frames
    frames = f.first_frame + np.arange(n_frames)
    times = (frames - 1) / f.point_rate
    is_model = np.array(is_output, dtype=bool)
    scale = length_factor(f.point_units)
    pts = f.points.copy()
    # exact zeros are a vendor's "no data", never a position
    zero = np.all(pts == 0.0, axis=2)
    pts[zero & ~is_model[None, :]] = np.nan

    def long(idx: np.ndarray) -> dict:
        k = len(idx)
        return {"frame": np.repeat(frames, k).astype(np.int32), "time_s": np.repeat(times, k),
                "label": np.tile(np.asarray(labels, dtype=object)[idx], n_frames),
                "xyz": pts[:, idx, :].reshape(-1, 3), "res": f.residuals[:, idx].reshape(-1)}

    mk = long(np.flatnonzero(~is_model))
    markers = pd.DataFrame({"capture_id": capture_id, "frame": mk["frame"], "time_s": mk["time_s"],
                            "marker": mk["label"], "x_m": mk["xyz"][:, 0] * scale, "y_m": mk["xyz"][:, 1] * scale,
                            "z_m": mk["xyz"][:, 2] * scale, "residual_m": mk["res"] * scale})
    mo = long(np.flatnonzero(is_model))
    model = pd.DataFrame({"capture_id": capture_id, "frame": mo["frame"], "time_s": mo["time_s"],
                          "output": mo["label"],
                          "kind": [kinds[x][0] for x in mo["label"]] if len(mo["label"]) else [],
                          "x": mo["xyz"][:, 0], "y": mo["xyz"][:, 1], "z": mo["xyz"][:, 2],
                          "unit": [kinds[x][1] for x in mo["label"]] if len(mo["label"]) else []})
    return markers, model


def _plate_params(f: C3DFile, n_used: int, notes: list[str]):
    types = f.numbers("FORCE_PLATFORM", "TYPE")
    channel = f.numbers("FORCE_PLATFORM", "CHANNEL")
    corners = f.numbers("FORCE_PLATFORM", "CORNERS")
    origin = f.numbers("FORCE_PLATFORM", "ORIGIN")
    cal = f.numbers("FORCE_PLATFORM", "CAL_MATRIX")
    if types is None or channel is None or corners is None:
        raise ValueError("FORCE_PLATFORM:TYPE, CHANNEL or CORNERS missing")
    types = types.ravel()
    channel = channel.reshape(len(channel), -1) if channel.ndim > 1 else channel.reshape(1, -1)
    corners = corners.reshape(-1, 4, 3)
    origin = np.zeros((n_used, 3)) if origin is None else origin.reshape(-1, 3)
    return types, channel, corners, origin, cal


def plate_tables(f: C3DFile, capture_id: str, notes: list[str], fz_min: float = 20.0,  # noqa: PLR0915 - the force-plate channels, type by type
                 zeroing: str = "file", moving: bool = False) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(plates, force_plates at the analog rate, force_plates_point at the point rate).

    ``zeroing``: ``file`` subtracts the baseline over FORCE_PLATFORM:ZERO frames when the file
    asks for it (1 <= first <= last) and the plate is unloaded there, and otherwise, when the
    plate's unloaded level is more than ``fz_min`` from zero, the mean of its quietest unloaded
    window (forceplate.unloaded_window: where a load comes and goes, or through a walk
    (``moving``) that never loads it), with a warning naming the plate and the offset;
    ``start`` uses the first 0.1 s when unloaded; ``none`` leaves the channels as recorded.
    A plate that cannot be computed (unsupported type, channel past the last) is reported in
    ``plates.error`` and the others go on.
    """
    empty = (pd.DataFrame(), pd.DataFrame(), pd.DataFrame())
    used = f.number("FORCE_PLATFORM", "USED", default=0) or 0
    n_used = int(used)
    if n_used <= 0 or f.analog.shape[1] == 0:
        return empty
    try:
        types, channel, corners, origin, cal = _plate_params(f, n_used, notes)
    except ValueError as exc:
        notes.append(f"force plates not read: {exc}")
        return empty
    lscale = length_factor(f.point_units)
    apf = f.analog_per_frame
    n_samples = f.analog.shape[0]
    sample = np.arange(n_samples)
    frame_of_sample = f.first_frame + sample // max(apf, 1)
    t_sample = (f.first_frame - 1) / f.point_rate + sample / f.analog_rate
    frames = f.first_frame + np.arange(f.n_frames)
    plates, analog_rows, point_rows = [], [], []
    zero = f.numbers("FORCE_PLATFORM", "ZERO")
    for p in range(n_used):
        row = {"capture_id": capture_id, "plate": p + 1, "type": None, "error": None}
        try:
            ptype = int(types[p]) if p < len(types) else None
            row["type"] = ptype
            if ptype not in forceplate.SUPPORTED_TYPES:
                raise ValueError(f"plate {p + 1}: type {ptype} is not supported (types 1-4 are)")
            k = forceplate.CHANNELS_PER_TYPE[ptype]
            if p >= len(channel) or channel.shape[1] < k or p >= len(corners):
                raise ValueError(f"plate {p + 1}: FORCE_PLATFORM:CHANNEL or CORNERS has no entry for it")
            chans = channel[p, :k].astype(int)
            if chans.min() < 1 or chans.max() > f.analog.shape[1]:
                raise ValueError(f"plate {p + 1}: channel {int(chans.max())} is past the "
                                 f"{f.analog.shape[1]} analog channels in the file")
            data = f.analog[:, chans - 1]
            units = [f.analog_units[c - 1] for c in chans]
            # moment channels may say their unit (Nmm, Nm), else they follow POINT:UNITS;
            # type 1's CoP channels are lengths in POINT:UNITS; type 3 has no moment channels
            moment_channel = {1: 5, 2: 3, 4: 3}.get(ptype)
            mscale = moment_length_factor(units[moment_channel], lscale) if moment_channel else lscale
            R, centre = forceplate.plate_frame(corners[p] * lscale)
            o = origin[p] * lscale if p < len(origin) else np.zeros(3)
            cm = None
            if ptype == 4:
                if cal is None:
                    raise ValueError(f"plate {p + 1}: type 4 without FORCE_PLATFORM:CAL_MATRIX")
                cm = forceplate.calibration_matrix(cal, p)
            data, how = _zeroed(data, ptype, zeroing, zero, f, apf, fz_min, p, notes)
            force, moment = forceplate.plate_wrench(ptype, data, o, cm, mscale, cop_scale=lscale)
            win, level, spread = forceplate.unloaded_window(force[:, 2], max(10, round(BASELINE_WINDOW_S * f.analog_rate)))
            removed = 0.0
            if (how is None and zeroing == "file" and win is not None and abs(level) > fz_min
                    and (spread > forceplate.LOAD_SPREAD_N or moving)):
                data, how, removed = _zero_on(data, ptype, win), "quietest", level
                force, moment = forceplate.plate_wrench(ptype, data, o, cm, mscale, cop_scale=lscale)
                t0, t1 = (win.start / f.analog_rate, win.stop / f.analog_rate)
                notes.append(f"plate {p + 1}: its unloaded baseline read {abs(level):.0f} N (no FORCE_PLATFORM:ZERO); "
                             f"zeroed on its quietest unloaded window, {t0:.2f}-{t1:.2f} s")
            # an unloaded level is known where a load came and went, through a walk, or near zero;
            # a standing subject's steady weight is no baseline
            known = win is not None and (spread > forceplate.LOAD_SPREAD_N or moving or abs(level) <= fz_min)
            baseline = abs(float(np.nanmean(force[win, 2]))) if known else float("nan")
            if forceplate.polarity_inverted(force, fz_min):
                notes.append(f"plate {p + 1}: the normal force points into the plate under load; "
                             f"channel polarity inverted so the reaction points up")
                force, moment = -force, -moment
            w = forceplate.lab_wrench(force, moment, R, centre, fz_min)
            fp = forceplate.to_point_rate(force, apf)
            mp = forceplate.to_point_rate(moment, apf)
            wp = forceplate.lab_wrench(fp, mp, R, centre, fz_min)
            row.update({"centre_x_m": centre[0], "centre_y_m": centre[1], "centre_z_m": centre[2],
                        **{f"corner{i + 1}_{a}_m": corners[p][i][j] * lscale
                           for i in range(4) for j, a in enumerate("xyz")},
                        "origin_x_m": o[0], "origin_y_m": o[1], "origin_z_m": o[2],
                        "channels": ",".join(str(c) for c in chans), "zeroing": how or "none",
                        "baseline_fz_n": baseline, "offset_removed_n": abs(removed)})
            analog_rows.append(wrench_frame(capture_id, p + 1, w, {"sample": sample.astype(np.int32),
                                                                     "frame": frame_of_sample.astype(np.int32),
                                                                     "time_s": t_sample}))
            point_rows.append(wrench_frame(capture_id, p + 1, wp, {"frame": frames.astype(np.int32),
                                                                     "time_s": (frames - 1) / f.point_rate}))
        except (ValueError, IndexError) as exc:
            row["error"] = str(exc)
            notes.append(str(exc))
        plates.append(row)
    cat = lambda rows: pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()  # noqa: E731
    return pd.DataFrame(plates), cat(analog_rows), cat(point_rows)


BASELINE_WINDOW_S = 0.05


def _zero_on(data, ptype, window):
    cols = [0, 1, 2, 5] if ptype == 1 else list(range(data.shape[1]))   # type 1: forces, Tz; not the CoP
    out = data.copy()
    out[:, cols] = forceplate.zero_offsets(data[:, cols], window)
    return out


def _zeroed(data, ptype, zeroing, zero, f, apf, fz_min, p, notes):
    """(channels, how they were zeroed: file | start | None)."""
    if zeroing == "none":
        return data, None
    window = None
    if zeroing == "file" and zero is not None and zero.size >= 2:
        a, b = int(zero.ravel()[0]), int(zero.ravel()[1])
        if 1 <= a <= b <= f.n_frames:
            window = slice((a - 1) * apf, b * apf)
    elif zeroing == "start":
        window = slice(0, max(1, int(round(0.1 * f.analog_rate))))
    if window is None:
        return data, None
    fz_cols = {1: [2], 2: [2], 4: [2], 3: [4, 5, 6, 7]}[ptype]
    fz = data[window][:, fz_cols].sum(axis=1)
    # a foot's load is judged frame by frame: single analog samples of an empty plate stray by
    # the fz_min (the sample's plates by 21 N at 1080 Hz) where their frame means do not
    per = max(apf, 1)
    if len(fz) >= per:
        fz = fz[:len(fz) // per * per].reshape(-1, per).mean(axis=1)
    if len(fz) and np.nanmax(np.abs(fz - np.nanmedian(fz))) > fz_min:
        notes.append(f"plate {p + 1}: the baseline window is loaded; not zeroed")
        return data, None
    return _zero_on(data, ptype, window), zeroing


def wrench_frame(capture_id, plate, w, index: dict) -> pd.DataFrame:
    """Rows of force_plates / force_plates_point from a wrench dict (see forceplate.lab_wrench)."""
    n = len(w["force"])
    return pd.DataFrame({"capture_id": capture_id, "plate": np.full(n, plate, dtype=np.int32), **index,
                         "fx_n": w["force"][:, 0], "fy_n": w["force"][:, 1], "fz_n": w["force"][:, 2],
                         "mx_nm": w["moment"][:, 0], "my_nm": w["moment"][:, 1], "mz_nm": w["moment"][:, 2],
                         "cop_x_m": w["cop"][:, 0], "cop_y_m": w["cop"][:, 1], "cop_z_m": w["cop"][:, 2],
                         "free_moment_nm": w["free_moment"]})


def event_table(f: C3DFile, capture_id: str) -> pd.DataFrame:
    """The C3D EVENT group: side, event (its label), time_s (EVENT:TIMES minutes*60 + seconds), frame."""
    used = int(f.number("EVENT", "USED", default=0) or 0)
    times = f.numbers("EVENT", "TIMES")
    if used <= 0 or times is None or times.size < 2 * used:
        return pd.DataFrame()
    t = times.reshape(-1, 2)[:used]
    t = t[:, 0] * 60.0 + t[:, 1]
    pad = lambda xs: (xs + [""] * used)[:used]  # noqa: E731
    ctx = pad(f.strings("EVENT", "CONTEXTS"))
    side = [{"left": "left", "right": "right"}.get(c.lower(), "general") for c in ctx]
    return pd.DataFrame({"capture_id": capture_id, "side": side, "event": pad(f.strings("EVENT", "LABELS")),
                         "time_s": t, "frame": (np.round(t * f.point_rate) + 1).astype(np.int32),
                         "subject_name": pad(f.strings("EVENT", "SUBJECTS")), "source": "c3d_event"})


def subject_parameters(f: C3DFile) -> dict:
    """Subject parameters stored in the file, SI where the unit is known.

    PROCESSING (Vicon: Bodymass kg, Height mm, LLegLength mm, ...) and SUBJECTS.
    """
    out: dict = {}
    names = [n for n in f.strings("SUBJECTS", "NAMES") if n.strip()]
    out["subject_name"] = names[0].strip() if names else strip_prefixes(f.point_labels, [])[1]
    sets = f.strings("SUBJECTS", "MARKER_SETS")
    out["marker_set"] = sets[0] if sets else None
    raw = {}
    for (g, n), p in f.params.items():
        if g == "PROCESSING" and p.bytes_per_element != -1:
            v = f.numbers(g, n)
            if v is not None and v.size == 1 and np.isfinite(v[0]):
                raw[n] = float(v[0])
    mm = 1e-3
    # a measurement of 0 (or less) is a field left empty, not a value
    given = lambda k, scale=1.0: raw[k] * scale if raw.get(k, 0) > 0 else None  # noqa: E731
    out["body_mass_kg"] = given("BODYMASS")
    out["height_m"] = given("HEIGHT", mm)
    out["leg_length_left_m"] = given("LLEGLENGTH", mm)
    out["leg_length_right_m"] = given("RLEGLENGTH", mm)
    out["subject_params"] = json.dumps(raw, sort_keys=True) if raw else None
    return out


def movement_extent_m(markers: pd.DataFrame) -> float:
    """Median over markers of the horizontal extent of their path (m); NaN when no data."""
    if markers.empty:
        return float("nan")
    g = markers.dropna(subset=["x_m"]).groupby("marker")
    if g.ngroups == 0:
        return float("nan")
    ext = np.hypot(g["x_m"].max() - g["x_m"].min(), g["y_m"].max() - g["y_m"].min())
    return float(np.median(ext))
