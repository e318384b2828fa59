"""Stage ``kinematics``: joint angles of the fitted digital human along every dynamic capture.

Reads ``captures``, ``subjects``, ``markers``, ``model_outputs`` and the subject's URDF; writes
``joint_angles``, ``pelvis_pose``, ``marker_residuals``, ``kinematics_quality`` and
``validation``. Markers are low-pass filtered (zero-lag Butterworth, default 6 Hz, the cutoff
the dynamics stage applies to the force plates too), then solved frame by frame
(:mod:`pipeline.core.ik`). A frame where a segment has fewer markers than it needs is kept, its
angles marked ``valid = false``; segments with no markers at all (arms of a lower-body set)
stay neutral and are listed in ``kinematics_quality.neutral_segments``, except a torso without
markers, which is held upright on average and keeps the pelvis's slow turns (``held_torso``)
instead of riding on its forward tilt and its stride-frequency obliquity and rotation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.body import human, markersets
from pipeline.core import filters, ik

# markers a segment needs in a frame for its pose to be known: the pelvis carries the chain
# (6 DOF: three markers); others two, but one where its joint turns in one DOF (knee, elbow)
# or where the capture holds the DOFs a single marker cannot tell apart as in the static
# (single_marker_dofs: a walk without the heel marker keeps its foot from the toe marker, as
# Plug-in Gait does). A hand on its finger marker alone is not known: the wrist's two turns
# would place that one point anyhow.
MIN_MARKERS = {"pelvis": 3}


DEFAULT_MIN = 2


LOCK_PRIOR = 1.0      # m^2/rad^2: held at zero, the static's angle (the static poses the model at zero)


SINGLE_MARKER_LOCKED = ("inversion",)


# A torso without markers (a lower-body marker set) would ride rigidly on the pelvis, whose
# obliquity and rotation swing a few degrees at the stride frequency (about 1 Hz) while the
# thorax counter-rotates (Perry & Burnfield 2010, ch. 9); carried onto the heaviest segment that
# swing, with the pelvis's forward tilt, put the model's ZMP 135-257 mm RMS off the plates on
# Plug-in Gait's lower-body fixtures (60-127 mm held). Below the stride frequency the trunk
# follows the pelvis (a curved path, a lean held throughout).
TORSO_HOLD_HZ = 0.3


def min_markers(segment: str, locked: set | frozenset = frozenset()) -> int:
    """Markers ``segment`` needs in a frame; ``locked``: the segments whose second DOF the
    capture holds (single_marker_dofs)."""
    j = next((j for j in human.load_definition().joints.values() if j.child == segment), None)
    if segment in MIN_MARKERS or j is None:
        return MIN_MARKERS.get(segment, DEFAULT_MIN)
    return 1 if len(j.dofs) == 1 or segment in locked else DEFAULT_MIN


# IK weights by segment: the legs and pelvis carry gait; an arm without a pronation DOF (the
# paper's 6-DOF arm) cannot follow its wrist markers exactly and must not pull the trunk
SEGMENT_WEIGHTS = {"pelvis": 1.0, "thigh": 1.0, "shank": 1.0, "foot": 1.0, "torso": 0.5, "head": 0.5,
                   "upper_arm": 0.2, "forearm": 0.2, "hand": 0.2}


PIG_REFERENCE = {   # ours (joint, dof) -> Vicon Plug-in Gait output, component, plane
    "hip": [("flexion", "HipAngles", 0, "sagittal"), ("adduction", "HipAngles", 1, "frontal"),
            ("internal_rotation", "HipAngles", 2, "transverse")],
    "knee": [("flexion", "KneeAngles", 0, "sagittal")],
    "ankle": [("dorsiflexion", "AnkleAngles", 0, "sagittal"), ("inversion", "AnkleAngles", 1, "frontal")],
}


@dataclass(frozen=True)
class KinematicsOptions:
    """Kinematics stage options: the markers' low-pass cutoff (Hz), the IK's iterations and its
    priors."""
    cutoff_hz: float = filters.DEFAULT_CUTOFF_HZ
    max_iter: int = 5
    # m^2/rad^2 pull toward zero (ik.solve_frame) by DOF name: a foot carrying only heel and toe
    # markers hardly sees its inversion, which otherwise swings to its limits absorbing what the
    # 2-DOF ankle cannot follow (measured on Plug-in Gait: 6-7 deg less sagittal ankle error at
    # 1e-3 than none; 1e-2 then takes the frontal ankle error against Vicon from 6.2 to 1.9 deg
    # over the ten trials and the sample's sagittal from 11.1/6.5 to 4.7/4.9 deg, for 0.2 mm
    # more marker RMS, and keeps the sample's inversion off its 35 deg limit)
    prior: tuple = (("inversion", 1e-2),)


class KinematicsError(ValueError):
    """A capture the inverse kinematics cannot solve (too few markers on a segment); the message
    says which."""
    pass


def cardan_zxy(R: np.ndarray) -> np.ndarray:
    """Angles (a, b, c) with R = Rz(a) Rx(b) Ry(c), for (n, 3, 3) rotations."""
    b = np.arcsin(np.clip(R[:, 2, 1], -1, 1))
    a = np.arctan2(-R[:, 0, 1], R[:, 1, 1])
    c = np.arctan2(-R[:, 2, 0], R[:, 2, 2])
    return np.column_stack([a, b, c])


def pelvis_angles(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis tilt (anterior +), obliquity (left side up +) and rotation (turned to the left +)
    in rad, relative to the direction of progression (the sign of the mean horizontal pelvis
    velocity along the lab axis it mostly moves on); and that direction (3,)."""
    from scipy.spatial.transform import Rotation

    from pipeline.body.human import R_STAND
    R = Rotation.from_quat(Q[:, 3:7]).as_matrix()
    d = np.nanmean(np.diff(Q[:, :2], axis=0), axis=0) if len(Q) > 1 else np.array([1.0, 0.0])
    axis = int(np.argmax(np.abs(d)))
    heading = np.zeros(3)
    heading[axis] = np.sign(d[axis]) or 1.0
    yaw = np.arctan2(heading[1], heading[0])
    P = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    rel = np.einsum("ij,njk->nik", (P @ R_STAND).T, R)
    a = cardan_zxy(rel)
    return np.column_stack([-a[:, 0], a[:, 1], a[:, 2]]), heading


def solve_capture(model, markers: pd.DataFrame, rate_hz: float, opts: KinematicsOptions = KinematicsOptions(),
                  weights: dict | None = None, untracked: set | frozenset = frozenset(), rename: dict | None = None):
    """IK of one capture's ``markers`` rows (``weights``: label -> weight, default by segment;
    ``untracked``: labels reported but not fitted, e.g. acromion markers, which ride on a
    scapula the model does not have; ``rename``: the capture's labels in the subject's marker
    set, walk_labels); returns a dict of arrays and the tables' inputs."""
    arrays, frames = markersets.marker_arrays(markers, rename)
    # virtual centroid markers (``A+B``, calibration.CENTROID_ROLES) are tracked in place of A, B
    virtual = [f.name[7:] for f in model.frames if f.name.startswith("marker_") and "+" in f.name]
    replaced = set()
    for v in virtual:
        parts = v.split("+")
        if all(p in arrays for p in parts):
            arrays[v] = np.mean([arrays[p] for p in parts], axis=0)
            replaced.update(parts)
    labels = [lab for lab in sorted(arrays) if model.existFrame(f"marker_{lab}")]
    mm = ik.marker_model(model, labels)
    if len(mm.labels) < 4:
        raise KinematicsError(f"only {len(mm.labels)} of the model's markers are in the capture")
    Y = np.stack([arrays[lab] for lab in mm.labels], axis=1)
    Y = filters.lowpass(Y, rate_hz, opts.cutoff_hz)
    base = lambda seg: SEGMENT_WEIGHTS.get(seg[:-2] if seg[-2:] in ("_l", "_r") else seg, 1.0)  # noqa: E731
    w = np.array([0.0 if lab in replaced or lab in untracked else (weights or {}).get(lab, base(seg))
                  for lab, seg in zip(mm.labels, mm.segment)])
    prior = np.zeros(model.nv)
    by_dof = dict(opts.prior)
    for j in range(2, model.njoints):
        for name, mu in by_dof.items():
            if model.names[j].endswith("_" + name):
                prior[model.idx_vs[j]] = mu
    held = single_marker_dofs(mm, w)
    for name in held:
        if model.existJointName(name):
            prior[model.idx_vs[model.getJointId(name)]] = LOCK_PRIOR
    locked = {j.child for j in human.load_definition().joints.values() for d in j.dofs if d.name in held}
    Q, res, iters = ik.solve(model, mm, Y, weights=w, max_iter=opts.max_iter, prior=prior)
    seen = np.isfinite(Y).all(axis=2)
    # markers per segment per frame, and which segments have none at all
    segs = sorted(set(mm.segment))
    counts = {s: seen[:, [k for k, g in enumerate(mm.segment) if g == s]].sum(axis=1) for s in segs}
    known = {s: counts[s] >= min_markers(s, locked) for s in segs}
    if not carried_by_lumbar(segs) and model.existJointName("lumbar_flexion"):
        Q = held_torso(model, Q, rate_hz)
    return {"frames": frames, "Q": Q, "residuals": res, "iterations": iters, "labels": mm.labels,
            "seen": seen, "known": known, "markered": set(segs),
            "tracked": w > 0}


def held_torso(model, Q: np.ndarray, rate_hz: float, cutoff_hz: float = TORSO_HOLD_HZ) -> np.ndarray:
    """The posture of a torso the capture has no markers on: a copy of the configurations Q
    (n, nq; base m and unit quaternion x, y, z, w, joints rad) sampled at ``rate_hz`` with the
    lumbar angles set so that the torso keeps the pelvis's attitude low-passed at ``cutoff_hz``
    (filters.lowpass; the heading, unwrapped through turns, apart from the tilt and obliquity,
    which are rotation vectors about their mean), turned so that its long axis is vertical on
    average, within the lumbar joint's limits. Frames whose pelvis is not finite keep their
    angles."""
    from scipy.spatial.transform import Rotation

    first = model.getJointId("lumbar_flexion")
    names = ("lumbar_flexion", "lumbar_lateral_bending", "lumbar_axial_rotation")
    iq = [model.joints[model.getJointId(nm)].idx_q for nm in names]
    ok = np.isfinite(Q[:, 3:7]).all(axis=1)
    out = Q.copy()
    if ok.sum() < 2:
        return out
    pelvis = Rotation.from_quat(Q[ok, 3:7])
    forward = pelvis.as_matrix()[:, :, 0]
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    rest = Rotation.from_euler("z", heading[:, None]).inv() * pelvis
    mean = rest.mean()
    # a steady turn is a ramp, which the filter's ends would bend: filtered about its chord
    chord = np.linspace(heading[0], heading[-1], len(heading))
    slow_heading = chord + filters.lowpass(heading - chord, rate_hz, cutoff_hz)
    slow = (Rotation.from_euler("z", slow_heading[:, None]) * mean
            * Rotation.from_rotvec(filters.lowpass((mean.inv() * rest).as_rotvec(), rate_hz, cutoff_hz)))
    place = model.jointPlacements[first].rotation
    # upright on average: its long axis (y) turned onto the vertical as the slow pelvis sees it,
    # which a turn leaves in place (the pelvis tilts 5-20 deg forward in these captures; the
    # tracked torsos lean 0-2 deg)
    up = (slow.as_matrix().transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])).mean(axis=0)
    axis = np.cross(place[:, 1], up)
    angle = np.arctan2(np.linalg.norm(axis), place[:, 1] @ up)
    slow = slow * Rotation.from_rotvec(axis / max(np.linalg.norm(axis), 1e-12) * angle)
    # the lumbar joint's rotation D = Rz(-flexion) Rx(lateral bending) Ry(axial rotation)
    # (schema/digital_human.toml's axes, in order) that turns the pelvis's child frame into the slow one's
    D = np.einsum("ji,njk,nkl,lm->nim", place, pelvis.as_matrix().transpose(0, 2, 1), slow.as_matrix(), place)
    a = cardan_zxy(D)
    angles = np.column_stack([-a[:, 0], a[:, 1], a[:, 2]])
    out[np.ix_(ok, iq)] = np.clip(angles, model.lowerPositionLimit[iq], model.upperPositionLimit[iq])
    return out


def carried_by_lumbar(segments) -> bool:
    """Whether any of ``segments`` (markered segment names) rides on the lumbar joint: the
    torso, the head or an arm (schema/digital_human.toml's tree)."""
    joints = human.load_definition().joints.values()
    above, grown = {"torso"}, True
    while grown:
        new = {j.child for j in joints if j.parent in above} - above
        above, grown = above | new, bool(new)
    return bool(above & set(segments))


UNTRACKED_ROLES = ("shoulder",)   # the acromion moves with the scapula, which the model lacks


def single_marker_dofs(mm, weights: np.ndarray) -> list[str]:
    """The inversion of each foot that carries a single tracked marker in this capture (its toe
    marker, no heel marker in the walk): one point places it exactly with two turns, so the
    second (inversion) would take up every error the 2-DOF ankle cannot follow (the foot's
    toe-out) and swing to its limits. It stays as in the static instead, as Plug-in Gait keeps
    such a foot from its static calibration."""
    tracked = {}
    for lab, seg, wt in zip(mm.labels, mm.segment, weights):
        if wt > 0:
            tracked.setdefault(seg, []).append(lab)
    return [d.name for j in human.load_definition().joints.values() if len(tracked.get(j.child, [])) == 1
            for d in j.dofs if d.dof in SINGLE_MARKER_LOCKED]


def walk_labels(markers: pd.DataFrame, ms, aliases: dict | None = None) -> dict:
    """capture label -> the subject's marker set's (MarkerSet.match) for a walk; a KinematicsError
    naming what the walk lacks of the set's required labels (a stray export beside the captures,
    a trial with another marker set), so that it is left out with its reason."""
    rename = ms.match(markers["marker"].unique(), aliases)
    # a walk's gaps are the frames' business (kinematics_quality): here, labels seen at all
    seen = {rename.get(lab, lab) for lab in markersets.present_labels(markers, 0.0)}
    lacks = ms.missing(seen, dynamic=True)
    if lacks:
        raise KinematicsError(f"the markers fit the subject's marker set ({ms.name}) only in part: it lacks "
                              f"{', '.join(lacks[:12])}{' ...' if len(lacks) > 12 else ''}")
    return rename


def aliases_of(sub: dict) -> dict:
    """The lab's marker names a subject was fitted with (subjects.marker_aliases)."""
    import json
    return json.loads(sub["marker_aliases"]) if isinstance(sub.get("marker_aliases"), str) else {}


def untracked_labels(ms) -> set:
    """The marker set's labels that do not follow the rigid segment they sit on (UNTRACKED_ROLES),
    left out of the fit."""
    return {lab for role in UNTRACKED_ROLES if role in ms.roles for _, side in ms.role_keys(role)
            for lab in ms.labels(role, side)}


def angle_rows(model, capture_id: str, frames: np.ndarray, rate_hz: float, Q: np.ndarray, known: dict) -> pd.DataFrame:
    """``joint_angles`` rows: every DOF, plus the pelvis angles; ``valid`` false where the
    child segment lacks markers in that frame (or the pelvis does)."""
    defs = human.load_definition()
    t = (frames - 1) / rate_hz
    pelvis_ok = known.get("pelvis", np.zeros(len(frames), bool))
    parts = []
    for j in defs.joints.values():
        seg_known = known.get(j.child)
        for d in j.dofs:
            if not model.existJointName(d.name):
                continue
            idx = model.joints[model.getJointId(d.name)].idx_q
            valid = pelvis_ok & (seg_known if seg_known is not None else np.zeros(len(frames), bool))
            parts.append(pd.DataFrame({"walk_id": capture_id, "variant": "as_measured",
                                       "frame": frames.astype(np.int32), "time_s": t,
                                       "joint": j.name, "dof": d.dof, "angle_rad": Q[:, idx], "valid": valid}))
    pel, _ = pelvis_angles(Q)
    for k, dof in enumerate(("tilt", "obliquity", "rotation")):
        parts.append(pd.DataFrame({"walk_id": capture_id, "variant": "as_measured",
                                   "frame": frames.astype(np.int32), "time_s": t,
                                   "joint": "pelvis", "dof": dof, "angle_rad": pel[:, k], "valid": pelvis_ok}))
    return pd.concat(parts, ignore_index=True)


def comparison(cid: str, quantity: str, joint: str, dof: str, plane: str, reference_output: str,
               ours: pd.Series, ref: pd.Series, units: str, min_frames: int = 3, phase: str = "all") -> dict | None:
    """One ``validation`` row: ours against the vendor's series (both indexed by frame) over the
    frames both have, the vendor's zeros (its "not computed") left out; ``phase`` names the
    frames the caller kept."""
    both = pd.concat([ours, ref], axis=1, keys=["ours", "ref"]).dropna()
    both = both[both["ref"] != 0]
    if len(both) < min_frames:
        return None
    diff = both["ours"] - both["ref"]
    return {"capture_id": cid, "quantity": quantity, "joint": joint, "dof": dof, "plane": plane,
            "reference": "vicon_pig", "reference_output": reference_output,
            "rms": float(np.sqrt(np.mean(diff ** 2))), "max_abs": float(np.abs(diff).max()),
            "mean_diff": float(diff.mean()), "corr": float(np.corrcoef(both["ours"], both["ref"])[0, 1]),
            "n_frames": int(len(both)), "units": units, "phase": phase}


def validation_rows(capture_id: str, angles: pd.DataFrame, outputs: pd.DataFrame | None) -> pd.DataFrame:
    """Ours against Vicon Plug-in Gait's angles stored in the same file (degrees; Plug-in Gait
    signs: flexion, adduction, internal rotation, dorsiflexion, inversion positive, as ours;
    both are Cardan flexion-adduction-rotation sequences, so no re-ordering is needed)."""
    rows = []
    if outputs is None or outputs.empty:
        return pd.DataFrame(rows)
    for joint, maps in PIG_REFERENCE.items():
        for side, S in (("l", "L"), ("r", "R")):
            for dof, label, comp, plane in maps:
                ref = outputs[outputs["output"] == S + label]
                ours = angles[(angles["joint"] == f"{joint}_{side}") & (angles["dof"] == dof) & angles["valid"]]
                if ref.empty or ours.empty:
                    continue
                unit = str(ref["unit"].iloc[0]).lower()
                scale = 1.0 if unit.startswith("deg") or unit == "" else np.degrees(1.0)
                r = ref.set_index("frame")["xyz"[comp]] * scale
                o = np.degrees(ours.set_index("frame")["angle_rad"])
                row = comparison(capture_id, "angle", f"{joint}_{side}", dof, plane, S + label, o, r, "deg")
                if row:
                    rows.append(row)
    return pd.DataFrame(rows)


def capture_tables(model, cid: str, rate: float, sol: dict, outputs: pd.DataFrame | None, opts: KinematicsOptions):
    """The kinematics stage's tables of one capture (pure): its joint angles, pelvis pose and
    residuals from the inverse kinematics' solution ``sol`` (solve_capture) at ``rate`` Hz,
    compared with the vendor's model ``outputs`` where the capture has them."""
    frames, Q, res = sol["frames"], sol["Q"], sol["residuals"]
    t = (frames - 1) / rate
    angles = angle_rows(model, cid, frames, rate, Q, sol["known"])
    pose = pd.DataFrame({"walk_id": cid, "variant": "as_measured", "frame": frames.astype(np.int32), "time_s": t,
                         "x_m": Q[:, 0], "y_m": Q[:, 1], "z_m": Q[:, 2],
                         "qx": Q[:, 3], "qy": Q[:, 4], "qz": Q[:, 5], "qw": Q[:, 6]})
    M = len(sol["labels"])
    resid = pd.DataFrame({"capture_id": cid, "frame": np.repeat(frames, M).astype(np.int32),
                          "marker": np.tile(sol["labels"], len(frames)), "residual_m": res.ravel()})
    resid = resid.dropna(subset=["residual_m"])
    all_segments = set(human.load_definition().segments)
    neutral = ", ".join(sorted(all_segments - sol["markered"])) or None
    dropped = int((~sol["known"].get("pelvis", np.zeros(len(frames), bool))).sum())
    q_rows = []
    tracked = sol.get("tracked", np.ones(len(sol["labels"]), bool))
    for k, lab in enumerate(sol["labels"] + ["all"]):
        r = res[:, k] if lab != "all" else res[:, tracked].ravel()
        r = r[np.isfinite(r)]
        q_rows.append({"capture_id": cid, "marker": lab, "rms_m": float(np.sqrt(np.mean(r ** 2))) if len(r) else None,
                       "max_m": float(r.max()) if len(r) else None, "frames_seen": int(len(r)) if lab != "all"
                       else int(sol["seen"].any(axis=1).sum()),
                       "frames_total": len(frames), "frames_dropped": dropped,
                       "tracked": bool(tracked[k]) if lab != "all" else True,
                       "neutral_segments": neutral, "cutoff_hz": opts.cutoff_hz,
                       "mean_iterations": float(sol["iterations"].mean())})
    return {"joint_angles": angles, "pelvis_pose": pose, "marker_residuals": resid,
            "kinematics_quality": pd.DataFrame(q_rows), "validation": validation_rows(cid, angles, outputs)}
