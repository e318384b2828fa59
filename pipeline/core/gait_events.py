"""Stage ``gait``: events, cycles, spatiotemporal parameters and time-normalised curves.

Reads ``events``, ``force_plates_point``, ``pelvis_pose`` and ``joint_angles`` (and the
subject's URDF for the heel and toe); writes ``gait_events``, ``gait_cycles`` and
``cycle_curves``. Events come, in this order of trust, from the file's EVENT group, from the
force plates (vertical force crossing a threshold; the foot is the one nearest the centre of
pressure; one foot per plate contact; a floor plate's onset is a strike only with the heel near
it, its offset a foot off only with the toe over it)
and from the kinematics (Zeni, Richards & Higginson 2008,
Gait Posture 27:710-714: foot strike at the heel's most anterior position relative to the
pelvis, foot off at the toe's most posterior); a lower-trust event within ``MERGE_S`` of a
higher-trust one of the same side and kind is the same event and is dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import sides

MERGE_S = 0.15


HEEL_MARGIN_M = 0.05   # the heel marker at a strike lies up to this far behind the heel's first contact


FILE_LABELS = {"foot strike": "foot_strike", "foot off": "foot_off"}


@dataclass(frozen=True)
class GaitOptions:
    """Gait stage options: the vertical force (N) a foot on a plate must exceed, and the shortest
    contact (s)."""
    fz_threshold_n: float = 20.0
    min_contact_s: float = 0.1


def configurations_from_tables(model, angles: pd.DataFrame, pose: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(frames, Q) rebuilt from ``pelvis_pose`` and ``joint_angles`` rows of one capture (or
    ``robot_trajectories`` rows: their ``joint`` is the model's joint name, without a ``dof``)."""
    import pinocchio as pin
    pose = pose.sort_values("frame")
    frames = pose["frame"].to_numpy()
    Q = np.tile(pin.neutral(model), (len(frames), 1))
    Q[:, :7] = pose[["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]].to_numpy()
    angles = angles[angles["joint"] != "pelvis"]
    names = angles["joint"] + "_" + angles["dof"] if "dof" in angles else angles["joint"]
    wide = angles.assign(name=names).pivot(index="frame", columns="name", values="angle_rad").reindex(frames)
    for name in wide.columns:
        if model.existJointName(name):
            Q[:, model.joints[model.getJointId(name)].idx_q] = wide[name].to_numpy()
    return frames, Q


def foot_points(model, Q: np.ndarray) -> dict:
    """side -> {"heel": (n, 3), "toe": (n, 3)} lab positions of the model's sole points."""
    import pinocchio as pin
    data = model.createData()
    ids = {(s, p): model.getFrameId(f"foot_{sides.LETTER[s]}_{p}") for s in sides.LETTER for p in ("heel", "toe")}
    out = {s: {p: np.zeros((len(Q), 3)) for p in ("heel", "toe")} for s in sides.LETTER}
    for i, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, q)
        for (s, p), f in ids.items():
            out[s][p][i] = data.oMf[f].translation
    return out


def progression(pelvis_xy: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of walking (lab), from the pelvis' net displacement."""
    d = np.nan_to_num(pelvis_xy[-1] - pelvis_xy[0])
    n = np.linalg.norm(d)
    return np.array([1.0, 0.0, 0.0]) if n < 1e-6 else np.array([d[0] / n, d[1] / n, 0.0])


def over_plates(xy: np.ndarray, geometry: pd.DataFrame | None, margin_m: float = 0.05) -> dict:
    """plate -> (n,) bool: the point (n, 2) lies over the plate's surface (its corners' bounding
    box in the lab, grown by ``margin_m``)."""
    out = {}
    if geometry is None:
        return out
    for g in geometry.itertuples():
        xs = [getattr(g, f"corner{k}_x_m") for k in range(1, 5)]
        ys = [getattr(g, f"corner{k}_y_m") for k in range(1, 5)]
        if not np.all(np.isfinite(xs + ys)):
            continue
        out[int(g.plate)] = ((xy[:, 0] >= min(xs) - margin_m) & (xy[:, 0] <= max(xs) + margin_m) &
                             (xy[:, 1] >= min(ys) - margin_m) & (xy[:, 1] <= max(ys) + margin_m))
    return out


def contacts(fz: np.ndarray, t: np.ndarray, threshold_n: float, min_s: float) -> list[tuple[float | None, float | None]]:
    """(onset time, offset time) of each run above the threshold lasting ``min_s``; None where
    the run touches the start or the end of the record (no event seen there)."""
    loaded = (np.nan_to_num(fz) > threshold_n).astype(np.int8)
    edges = np.diff(np.concatenate([[0], loaded, [0]]))
    out = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if t[b - 1] - t[a] < min_s:
            continue
        out.append((t[a] if a > 0 else None, t[b] if b < len(t) else None))
    return out


def floor_plates(geometry: pd.DataFrame | None, tol_m: float = 0.02) -> set:
    """The plates whose surface is level with the lowest one's (within tol_m): those in the
    floor, not a step's."""
    if geometry is None or geometry.empty or "centre_z_m" not in geometry:
        return set()
    z = geometry.set_index("plate")["centre_z_m"]
    return {int(p) for p, h in z.items() if np.isfinite(h) and h - z.min() < tol_m}


def plate_contacts(plates: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, opts: GaitOptions,
                   geometry: pd.DataFrame | None = None, analog: pd.DataFrame | None = None) -> list:
    """Each plate contact: (plate, side, first frame, end frame (exclusive), onset seen, offset
    seen). Timed on the analog samples when given (else the frames), at the nearest frame. The
    foot is the one over the plate during the contact if only one is; else the one whose
    heel-toe midpoint is nearest the centre of pressure."""
    out = []
    if plates is None or plates.empty:
        return out
    over = {s: over_plates(0.5 * (feet[s]["heel"] + feet[s]["toe"])[:, :2], geometry) for s in sides.LETTER}
    # a floor plate times a foot's landing and leaving only where the foot lands and leaves on
    # it: the heel marker (behind and above the heel's first contact) within HEEL_MARGIN_M of it
    # at the onset, the toe marker (behind the toes' last contact) over it at the offset. A foot
    # that lands beside the plate and rolls on, or rolls off its edge, is on the floor meanwhile
    # (those events come from the kinematics); off a raised plate (a step) there is no floor.
    heel_over = {s: over_plates(feet[s]["heel"][:, :2], geometry, margin_m=HEEL_MARGIN_M) for s in sides.LETTER}
    toe_over = {s: over_plates(feet[s]["toe"][:, :2], geometry, margin_m=0.0) for s in sides.LETTER}
    level = floor_plates(geometry)
    index = {f: i for i, f in enumerate(frames)}
    for plate, g in plates.groupby("plate"):
        g = g.sort_values("frame")
        src = g
        if analog is not None and not analog.empty and (analog["plate"] == plate).any():
            src = analog[analog["plate"] == plate].sort_values("sample")
        fr = g["frame"].to_numpy()
        cop = g[["cop_x_m", "cop_y_m"]].to_numpy()
        for t_on, t_off in contacts(src["fz_n"].to_numpy(), src["time_s"].to_numpy(), opts.fz_threshold_n,
                                    opts.min_contact_s):
            f_on = int(np.round(t_on * rate)) + 1 if t_on is not None else int(fr[0])
            f_off = int(np.round(t_off * rate)) + 1 if t_off is not None else int(fr[-1]) + 1
            k = np.flatnonzero((fr >= f_on) & (fr < f_off))
            rows = [index.get(f) for f in fr[k]]
            ok = [i for i, r in enumerate(rows) if r is not None and np.isfinite(cop[k[i]]).all()]
            if not ok:
                continue
            at = [rows[i] for i in ok]
            on = [s for s in sides.LETTER if int(plate) in over[s] and over[s][int(plate)][at].mean() > 0.8]
            if len(on) == 1:
                side = on[0]
            else:
                dist = {s: float(np.nanmedian(np.linalg.norm(0.5 * (feet[s]["heel"] + feet[s]["toe"])[at, :2]
                                                             - cop[k[ok]], axis=1))) for s in sides.LETTER}
                side = min(dist, key=dist.get)
            heel, toe = (m[side].get(int(plate)) if int(plate) in level else None for m in (heel_over, toe_over))
            seen_on = t_on is not None and (heel is None or bool(heel[at[0]]))
            seen_off = t_off is not None and (toe is None or bool(toe[at[-1]]))
            out.append((int(plate), side, f_on, f_off, seen_on, seen_off))
    return out


def plate_events(plates: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, opts: GaitOptions,
                 geometry: pd.DataFrame | None = None, analog: pd.DataFrame | None = None) -> list:
    """Foot strike at each plate contact's onset, foot off at its end (where seen)."""
    out = []
    for plate, side, f_on, f_off, seen_on, seen_off in plate_contacts(plates, feet, frames, rate, opts, geometry,
                                                                      analog):
        if seen_on:
            out.append((side, "foot_strike", f_on, "force_plate", plate))
        if seen_off:
            out.append((side, "foot_off", f_off, "force_plate", plate))
    return out


def kinematic_events(feet: dict, pelvis: np.ndarray, frames: np.ndarray, rate: float,
                     geometry: pd.DataFrame | None = None) -> list:
    """Zeni et al. (2008): heel-minus-pelvis maxima (strike) and toe-minus-pelvis minima (off)
    along the direction of progression; each flagged where a plate times it instead (a strike
    with the heel near a plate, a foot off with the toe over one: plate_contacts' rule). Shifted
    to the plates' timing by ``calibrated`` (Zeni's foot strike runs early of the force onset,
    here by 2-8 frames at 100 Hz)."""
    from scipy.signal import find_peaks
    d = progression(pelvis[:, :2])
    out = []
    for s in sides.LETTER:
        heel = (feet[s]["heel"] - pelvis) @ d
        toe = (feet[s]["toe"] - pelvis) @ d
        for sig, kind in ((heel, "foot_strike"), (-toe, "foot_off")):
            if not np.isfinite(sig).any():
                continue
            peaks, _ = find_peaks(np.nan_to_num(sig, nan=-np.inf), distance=max(1, int(0.4 * rate)),
                                  prominence=0.05)
            strike = kind == "foot_strike"
            plated = over_plates(feet[s]["heel" if strike else "toe"][:, :2], geometry, HEEL_MARGIN_M if strike else 0.0)
            on_plate = np.any(list(plated.values()), axis=0) if plated else np.zeros(len(sig), bool)
            out += [(s, kind, int(frames[p]), "kinematics", bool(on_plate[p])) for p in peaks
                    if 0 < p < len(sig) - 1]
    return out


def calibrated(kin: list, plate: list, rate: float) -> list:
    """Kinematic events shifted by their median lag to the plate events of the same steps (per
    side and kind where that side has any, else per kind); those a plate times are then dropped."""
    def lags(kind, side=None):
        return [p[2] - k[2] for k in kin if k[1] == kind and (side is None or k[0] == side) for p in plate
                if p[1] == kind and p[0] == k[0] and abs(p[2] - k[2]) / rate < MERGE_S]
    out = []
    for kind in ("foot_strike", "foot_off"):
        for side in sides.LETTER:
            lag = lags(kind, side) or lags(kind)
            shift = int(np.round(np.median(lag))) if lag else 0
            out += [(k[0], k[1], k[2] + shift, k[3], None) for k in kin if k[1] == kind and k[0] == side and not k[4]]
    return out


def stance(events: pd.DataFrame | None, frames: np.ndarray) -> dict:
    """side -> (n,) bool: the foot is on the ground, from foot strike to the next foot off (before
    a side's first event, the opposite of what that event starts); sides without events absent."""
    out = {}
    if events is None or events.empty:
        return out
    for side in sides.LETTER:
        ev = events[events.side == side].sort_values("frame")
        if ev.empty:
            continue
        down = np.zeros(len(frames), bool)
        state = ev.iloc[0]["event"] == "foot_off"          # a foot that comes off was down before
        last = frames[0]
        for e in ev.itertuples():
            down[(frames >= last) & (frames < e.frame)] = state
            state, last = e.event == "foot_strike", e.frame
        down[frames >= last] = state
        out[side] = down
    return out


def merge_events(sources: list[list], rate: float) -> pd.DataFrame:
    """Most trusted first; a later source's event near an earlier one's (same side and kind) is
    the same event."""
    kept: list = []
    for events in sources:
        for ev in events:
            if not any(k[0] == ev[0] and k[1] == ev[1] and abs(k[2] - ev[2]) / rate < MERGE_S for k in kept):
                kept.append(ev)
    df = pd.DataFrame(kept, columns=["side", "event", "frame", "source", "plate"])
    return df.sort_values(["frame", "side"]).reset_index(drop=True)


def cycles(events: pd.DataFrame, feet: dict, frames: np.ndarray, rate: float, pelvis: np.ndarray) -> pd.DataFrame:
    """One row per ipsilateral foot strike to foot strike."""
    d = progression(pelvis[:, :2])
    lateral = np.array([-d[1], d[0], 0.0])
    index = {f: i for i, f in enumerate(frames)}
    rows = []
    for side in sides.LETTER:
        other = "right" if side == "left" else "left"
        fs = events[(events.side == side) & (events.event == "foot_strike")]["frame"].to_numpy()
        fo = events[(events.side == side) & (events.event == "foot_off")]["frame"].to_numpy()
        ofs = events[(events.side == other) & (events.event == "foot_strike")]["frame"].to_numpy()
        ofo = events[(events.side == other) & (events.event == "foot_off")]["frame"].to_numpy()
        for k, (a, b) in enumerate(zip(fs[:-1], fs[1:])):
            if a not in index or b not in index:
                continue
            T = (b - a) / rate
            heel_a, heel_b = feet[side]["heel"][index[a]], feet[side]["heel"][index[b]]
            off = fo[(fo > a) & (fo < b)]
            c_off = ofo[(ofo > a) & (ofo < b)]
            c_fs = ofs[(ofs > a) & (ofs < b)]
            stance = (off[0] - a) / rate / T * 100 if len(off) else np.nan
            ds = np.nan
            if len(off) and len(c_off) and len(c_fs):
                ds = ((c_off[0] - a) + (off[0] - c_fs[0])) / rate / T * 100
            other_heel = feet[other]["heel"][index[b]]
            rows.append({"side": side, "cycle": k + 1, "start_frame": int(a), "end_frame": int(b),
                         "start_s": (a - 1) / rate, "end_s": (b - 1) / rate, "stride_time_s": T,
                         "stride_length_m": float(abs((heel_b - heel_a) @ d)),
                         "step_length_m": float((heel_b - other_heel) @ d),
                         "step_width_m": float(abs((heel_b - other_heel) @ lateral)),
                         "cadence_steps_min": 120.0 / T, "speed_m_s": float(abs((heel_b - heel_a) @ d)) / T,
                         "stance_pct": stance, "swing_pct": 100 - stance if np.isfinite(stance) else np.nan,
                         "double_support_pct": ds})
    return pd.DataFrame(rows)


def curves(angles: pd.DataFrame, cyc: pd.DataFrame, rate: float) -> pd.DataFrame:
    """Every joint angle over each cycle at 0, 1, ..., 100 % (linear interpolation in time);
    a cycle with any invalid frame for a DOF leaves that DOF out."""
    pct = np.arange(101)
    parts = []
    for (joint, dof), g in angles.groupby(["joint", "dof"], sort=False):
        g = g.sort_values("frame")
        f, a, v = g["frame"].to_numpy(), g["angle_rad"].to_numpy(), g["valid"].to_numpy()
        for c in cyc.itertuples():
            m = (f >= c.start_frame) & (f <= c.end_frame)
            if m.sum() < 3 or not v[m].all():
                continue
            x = c.start_frame + pct / 100 * (c.end_frame - c.start_frame)
            parts.append(pd.DataFrame({"side": c.side, "cycle": c.cycle, "joint": joint, "dof": dof,
                                       "pct": pct.astype(np.int32), "angle_rad": np.interp(x, f[m], a[m])}))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def file_events(events: pd.DataFrame | None) -> list:
    """The foot strikes and foot offs an ``events`` table (the file's C3D events) holds, as (side,
    event, frame, source, plate)."""
    if events is None or events.empty:
        return []
    out = []
    for r in events.itertuples():
        kind = FILE_LABELS.get(str(r.event).strip().lower())
        if kind and r.side in sides.LETTER:
            out.append((r.side, kind, int(r.frame), "c3d_event", None))
    return out


def marker_feet(markers: pd.DataFrame | None, ms, frames: np.ndarray, rate: float, feet: dict,
                aliases: dict | None = None) -> dict:
    """side -> {"heel", "toe"}: the marker set's heel and toe markers (low-pass 6 Hz) where the
    capture has them, else the model's sole points (Zeni et al. used the markers); ``aliases``:
    the lab's marker names."""
    from pipeline.body.markersets import marker_arrays
    from pipeline.core.filters import lowpass
    if markers is None or ms is None:
        return feet
    arrays, mframes = marker_arrays(markers, ms.match(markers["marker"].unique(), aliases))
    idx = np.searchsorted(mframes, frames)
    out = {}
    for side in sides.LETTER:
        out[side] = {}
        for part, role in (("heel", "heel"), ("toe", "toe")):
            labs = ms.labels(role, side)
            if labs and all(lab in arrays for lab in labs) and np.all(idx < len(mframes)):
                out[side][part] = lowpass(np.mean([arrays[lab] for lab in labs], axis=0), rate)[idx]
            else:
                out[side][part] = feet[side][part]
    return out


def analyse(model, cid: str, rate: float, angles, pose, plates, events, opts: GaitOptions = GaitOptions(),
            markers: pd.DataFrame | None = None, marker_set=None, geometry: pd.DataFrame | None = None,
            analog: pd.DataFrame | None = None, aliases: dict | None = None):
    """All three tables for one capture (``plates``: its ``force_plates_point`` rows,
    ``geometry``: its ``plates`` rows, ``analog``: its ``force_plates`` rows)."""
    frames, Q = configurations_from_tables(model, angles, pose)
    feet = foot_points(model, Q)
    pelvis = Q[:, :3]
    on_plates = plate_events(plates, feet, frames, rate, opts, geometry, analog)
    kin = kinematic_events(marker_feet(markers, marker_set, frames, rate, feet, aliases), pelvis, frames, rate, geometry)
    ev = merge_events([file_events(events), on_plates, calibrated(kin, on_plates, rate)], rate)
    ev.insert(0, "capture_id", cid)
    ev["time_s"] = (ev["frame"] - 1) / rate
    cyc = cycles(ev, feet, frames, rate, pelvis)
    if len(cyc):
        cyc.insert(0, "capture_id", cid)
    cur = curves(angles, cyc, rate) if len(cyc) else pd.DataFrame()
    if len(cur):
        cur.insert(0, "capture_id", cid)
    return {"gait_events": ev, "gait_cycles": cyc, "cycle_curves": cur}
