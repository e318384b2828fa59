"""Stage ``export`` (``gaitware export opensim``, and the last stage of ``gaitware all``):
gaitware's results as OpenSim opens them, under DERIVED/opensim/<subject_id>/:

- ``<subject_id>.osim``: the subject's digital human as an OpenSim 4 model (pipeline/body/osim.py);
- ``<capture>.trc``: the capture's markers as measured, in OpenSim's y-up lab, in m;
- ``<capture>_ik.mot``: our inverse kinematics as the model's coordinates (the six pelvis
  coordinates and every DOF; rotations in degrees, translations in m);
- ``<capture>_ik_markers.trc`` and ``<capture>_ik_setup.xml``: the markers as our inverse
  kinematics fitted them (low-pass filtered, the wrist centroids formed) and the setup of
  OpenSim's InverseKinematicsTool with our cost (marker weights, priors as coordinate tasks, divided
  by the summed weight of the markers seen, as OpenSim's marker cost is);
- ``<capture>_grf.mot`` and ``<capture>_grf.xml``: the plates' ground reactions as our inverse
  dynamics applied them (filtered, each plate's wrench on the foot it carried, zero elsewhere) and
  the ExternalLoads naming them, one ExternalForce per plate and foot;
- ``<capture>_id.sto`` and ``<capture>_id_setup.xml``: our joint torques (N m, NaN where a leg's
  ground reaction is unknown), the pelvis' residuals as its six coordinates' generalised forces
  (``pelvis_tx_force`` ... N, ``pelvis_rz_moment`` ... N m, ``osim.pelvis_forces``; NaN where
  the ``residuals`` table is: a foot down off the plates or partly off its plate, a plate's load
  no foot carries, a frame it lacks; left out without that table), and the setup of OpenSim's
  InverseDynamicsTool over the ``_ik.mot``.

Each file is written atomically; a subject or capture whose inputs are unchanged is skipped.
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from pipeline import store
from pipeline.body import human, osim, sides
from pipeline.core import gait_events, inverse_dynamics, joint_angles
from pipeline.io import opensim_files, opensim_setup
from pipeline.stages import kinematics, runner
from pipeline.stages.runner import Stage, Unit

EXPORT_VERSION = "7"
STAGE = Stage("export", EXPORT_VERSION,
              reads=("markers", "joint_angles", "pelvis_pose", "joint_loads", "force_plates_point", "force_plates",
                     "plates", "residuals"),
              writes=("stage_failures",))
FORMATS = ("opensim",)
# m^2/rad^2, against OpenSim's marker cost, a weighted mean (opensim_setup.ik_setup_xml): a
# coordinate task that holds a DOF at the .mot's value (a torso held upright); heavier ones (1e3)
# stall OpenSim's optimiser: the legs then end 2 deg from the optimum
HOLD_WEIGHT = 1e-2


def folder(subject_id: str) -> str:
    """A subject's export folder, relative to DERIVED."""
    return f"opensim/{store.safe_name(subject_id)}"


def _model(derived: Path, sid: str, sub: dict) -> list:
    model = human.load_urdf(derived / sub["model_path"])
    return [(None, f"{folder(sid)}/{store.safe_name(sid)}.osim", osim.model_xml(model, sid).encode())]


def _options(derived: Path, stage: str, cid: str, default):
    """The options the stage ran with on this capture (its state), else the defaults."""
    got = runner.options_of(derived, stage, cid) or {}
    fields = {k: tuple(map(tuple, v)) if isinstance(v, list) and v and isinstance(v[0], list) else
              tuple(v) if isinstance(v, list) else v for k, v in got.items() if k in default.__dataclass_fields__}
    return type(default)(**{**default.__dict__, **fields})


def _ik_files(derived: Path, row: dict, sub: dict, model, markers, times) -> tuple[str, dict, dict]:
    """The ``_ik_markers.trc`` (``times`` s: the markers' frames in order) and the IK setup's
    tasks: (its text, the markers' weights, the coordinates' tasks)."""
    cid, rate = row["capture_id"], float(row["point_rate_hz"])
    opts = _options(derived, "kinematics", cid, joint_angles.KinematicsOptions())
    p = joint_angles.ik_problem(model, markers, rate, opts, **kinematics.marker_inputs(row, sub, markers))
    name_of = {frame: name for name, frame in osim.marker_frames(model).items()}
    keep = [k for k, lab in enumerate(p.markers.labels) if f"marker_{lab}" in name_of]
    labels = [name_of[f"marker_{p.markers.labels[k]}"] for k in keep]
    trc = opensim_files.trc_text(labels, times, p.targets[:, keep], rate)
    weights = dict(zip(labels, p.weights[keep].tolist()))
    # OpenSim's marker cost is ours over the summed weight of the markers seen in the frame (and
    # halved, as its coordinate tasks are): our priors, divided by that sum, are the same cost
    seen = np.isfinite(p.targets[:, keep]).all(axis=2)
    total = float(np.median((seen * p.weights[keep]).sum(axis=1))) if len(seen) else 0.0
    if not total > 0:
        raise ValueError(f"{cid}: no fitted marker the OpenSim model carries is seen in most frames")
    tasks = {model.names[j]: (float(p.prior[model.idx_vs[j]]) / total, 0.0) for j in range(2, model.njoints)
             if p.prior[model.idx_vs[j]] > 0}
    if not joint_angles.carried_by_lumbar(set(p.markers.segment)):
        # our torso without markers is held upright after the fit (joint_angles.held_torso): OpenSim
        # holds it at our angles
        tasks.update({n: (HOLD_WEIGHT, None) for n in model.names if n.startswith("lumbar_")})
    return trc, weights, tasks


def _grf_columns(row: dict, t: dict, model, frames, Q, opts) -> tuple[dict, list]:
    """The ground reactions our dynamics (its options ``opts``) applied, per plate and foot, in
    OpenSim's y-up ground: ``_grf.mot``'s columns and the ExternalForces naming them."""
    rate = float(row["point_rate_hz"])
    ids, F, C, T = inverse_dynamics.plate_arrays(t["force_plates_point"], frames, rate, opts.cutoff_hz)
    carrier = inverse_dynamics.plate_carriers(t["force_plates_point"], gait_events.foot_points(model, Q), frames, rate,
                                              ids, opts.fz_threshold_n, t["plates"], t["force_plates"])
    foot = {j.name: j.child for j in human.load_definition().joints.values()}
    R = opensim_files.Y_UP_TO_Z_UP            # z-up -> y-up: v @ R (R^T v)
    columns, forces = {}, []
    for k, pid in enumerate(ids):
        torque = np.zeros_like(F[:, k])
        torque[:, 2] = T[:, k]
        y_up = {what: np.nan_to_num(v) @ R for what, v in (("ground_force_v", F[:, k]), ("ground_force_p", C[:, k]),
                                                             ("ground_torque_", torque))}
        for side in sides.NAMES:
            on = (carrier[:, k] == side) & np.isfinite(F[:, k]).all(axis=1)
            if not on.any():
                continue
            prefix = f"plate{pid}_{side}_"
            for what, v in y_up.items():
                v = np.where(on[:, None], v, 0.0)
                columns.update({f"{prefix}{what}{a}": v[:, i] for i, a in enumerate("xyz")})
            forces.append({"name": f"plate{pid}_{side}", "body": foot[f"ankle_{sides.LETTER[side]}"],
                           "prefix": prefix})
    return columns, forces


def _capture(derived: Path, row: dict, sub: dict, t: dict) -> list:
    cid, where, rate = row["capture_id"], folder(row["subject_id"]), float(row["point_rate_hz"])
    name, osim_file = store.safe_name(cid), f"{store.safe_name(row['subject_id'])}.osim"
    model = human.load_urdf(derived / sub["model_path"])
    mk = t["markers"]
    labels = sorted(mk["marker"].unique())
    frames = np.sort(mk["frame"].unique())
    wide = mk.pivot(index="frame", columns="marker", values=["x_m", "y_m", "z_m"]).reindex(frames)
    xyz = np.stack([wide[c].reindex(columns=labels).to_numpy() for c in ("x_m", "y_m", "z_m")], axis=2)
    times = mk.drop_duplicates("frame").set_index("frame")["time_s"].reindex(frames).to_numpy()
    trc = opensim_files.trc_text(labels, times, xyz, rate)
    angles = t["joint_angles"][t["joint_angles"]["variant"] == "as_measured"]
    pose = t["pelvis_pose"][t["pelvis_pose"]["variant"] == "as_measured"]
    f, Q = gait_events.configurations_from_tables(model, angles, pose)
    coords = osim.coordinates(model, Q)
    columns = {k: v if k in osim.PELVIS[:3] else np.degrees(v) for k, v in coords.items()}
    pose_t = pose.sort_values("frame")["time_s"].to_numpy()
    mot = opensim_files.mot_text(f"{cid}_ik", pose_t, columns, in_degrees=True)
    ik_trc, weights, tasks = _ik_files(derived, row, sub, model, mk, times)
    setup = opensim_setup.ik_setup_xml(f"{cid}_ik", osim_file, f"{name}_ik_markers.trc", f"{name}_opensim_ik.mot",
                                       (float(times[0]), float(times[-1])), weights, tasks,
                                       f"{name}_ik.mot" if any(v is None for _, v in tasks.values()) else None)
    files = [(None, f"{where}/{name}.trc", trc.encode()), (None, f"{where}/{name}_ik.mot", mot.encode()),
             (None, f"{where}/{name}_ik_markers.trc", ik_trc.encode()),
             (None, f"{where}/{name}_ik_setup.xml", setup.encode())]
    loads = t["joint_loads"]
    if loads is None or t["force_plates_point"] is None:
        return files
    dyn = _options(derived, "dynamics", cid, inverse_dynamics.DynamicsOptions())
    grf, forces = _grf_columns(row, t, model, f, Q, dyn)
    loads = loads[loads["variant"] == "as_measured"]
    torques = loads.assign(c=loads["joint"].str.cat(loads["dof"], sep="_") + "_moment").pivot(
        index="frame", columns="c", values="torque_nm").reindex(f)
    order = [f"{n}_moment" for n in coords if n not in osim.PELVIS and f"{n}_moment" in torques.columns]
    id_columns = pelvis_columns(t["residuals"], f, coords)
    id_columns.update({c: torques[c].to_numpy() for c in order})
    sto = opensim_files.mot_text(f"{cid}_id", pose_t, id_columns, in_degrees=False)
    cutoff = dyn.cutoff_hz
    id_setup = opensim_setup.id_setup_xml(f"{cid}_id", osim_file, f"{name}_ik.mot", f"{name}_grf.xml",
                                          f"{name}_opensim_id.sto", (float(pose_t[0]), float(pose_t[-1])),
                                          cutoff if cutoff > 0 else -1.0)
    return files + [
        (None, f"{where}/{name}_grf.mot", opensim_files.mot_text(f"{cid}_grf", pose_t, grf, in_degrees=False).encode()),
        (None, f"{where}/{name}_grf.xml", opensim_setup.external_loads_xml(forces, f"{name}_grf.mot").encode()),
        (None, f"{where}/{name}_id.sto", sto.encode()), (None, f"{where}/{name}_id_setup.xml", id_setup.encode())]


def pelvis_columns(res, frames: np.ndarray, coords: dict) -> dict:
    """The _id.sto's six pelvis columns (osim.pelvis_forces) from the capture's ``residuals``
    rows at ``frames``; none without them."""
    if res is None:
        return {}
    res = res[res["variant"] == "as_measured"].set_index("frame").reindex(frames)
    return osim.pelvis_forces(coords, res[["fx_n", "fy_n", "fz_n"]].to_numpy(float),
                              res[["mx_nm", "my_nm", "mz_nm"]].to_numpy(float))


def run(derived: Path, fmt: str = "opensim", force: bool = False) -> dict:
    """Every fitted subject's model and every dynamic capture's files (the module's list), in
    ``fmt`` (opensim); a subject or capture that fails is recorded in ``stage_failures``."""
    if fmt not in FORMATS:
        raise ValueError(f"gaitware export {fmt}: no such format (one of {', '.join(FORMATS)})")
    derived = Path(derived).resolve()
    subjects = store.fitted_subjects(derived)
    units = [Unit(f"{sid}.osim", "models", {"model": store.sha256_file(derived / s["model_path"]),
                                             "version": EXPORT_VERSION}, partial(_model, derived, sid, s),
                  f"subject {sid}") for sid, s in sorted(subjects.items())]
    m_written, m_failed = runner.refresh_all(derived, "export_model", units, force, noun="subjects",
                                             keep={u.uid for u in units})
    s = runner.run(derived, STAGE.name, EXPORT_VERSION, {"format": fmt}, ("markers", "pelvis_pose"), STAGE.reads,
                   partial(_capture, derived), force)
    return {**s, "subjects": len(units), "subjects_written": m_written, "subjects_failed": m_failed}
