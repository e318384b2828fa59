"""Stage ``export`` (``gaitware export opensim``): gaitware's results as OpenSim opens them, under
DERIVED/opensim/<subject_id>/:

- ``<subject_id>.osim``: the subject's digital human as an OpenSim 4 model (pipeline/body/osim.py);
- ``<capture>.trc``: the capture's markers as measured, in OpenSim's y-up lab, in m;
- ``<capture>_ik.mot``: our inverse kinematics as the model's coordinates (the six pelvis
  coordinates and every DOF; rotations in degrees, translations in m).

Each file is written atomically; a subject or capture whose inputs are unchanged is skipped.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline import store
from pipeline.body import human, osim
from pipeline.core import gait_events
from pipeline.io import opensim_files
from pipeline.stages.runner import Stage, Unit

EXPORT_VERSION = "1"
STAGE = Stage("export", EXPORT_VERSION, reads=("markers", "joint_angles", "pelvis_pose"), writes=("stage_failures",))
FORMATS = ("opensim",)


def folder(subject_id: str) -> str:
    """A subject's export folder, relative to DERIVED."""
    return f"opensim/{store.safe_name(subject_id)}"


def _model(derived: Path, sid: str, sub: dict) -> list:
    model = human.load_urdf(derived / sub["model_path"])
    return [(None, f"{folder(sid)}/{store.safe_name(sid)}.osim", osim.model_xml(model, sid).encode())]


def _capture(derived: Path, row: dict, sub: dict, t: dict) -> list:
    cid, where = row["capture_id"], folder(row["subject_id"])
    model = human.load_urdf(derived / sub["model_path"])
    mk = t["markers"]
    labels = sorted(mk["marker"].unique())
    frames = np.sort(mk["frame"].unique())
    wide = mk.pivot(index="frame", columns="marker", values=["x_m", "y_m", "z_m"]).reindex(frames)
    xyz = np.stack([wide[c].reindex(columns=labels).to_numpy() for c in ("x_m", "y_m", "z_m")], axis=2)
    times = mk.drop_duplicates("frame").set_index("frame")["time_s"].reindex(frames).to_numpy()
    trc = opensim_files.trc_text(labels, times, xyz, float(row["point_rate_hz"]))
    angles = t["joint_angles"][t["joint_angles"]["variant"] == "as_measured"]
    pose = t["pelvis_pose"][t["pelvis_pose"]["variant"] == "as_measured"]
    f, Q = gait_events.configurations_from_tables(model, angles, pose)
    coords = osim.coordinates(model, Q)
    columns = {k: v if k in osim.PELVIS[:3] else np.degrees(v) for k, v in coords.items()}
    pose_t = pose.sort_values("frame")["time_s"].to_numpy()
    mot = opensim_files.mot_text(f"{cid}_ik", pose_t, columns, in_degrees=True)
    return [(None, f"{where}/{store.safe_name(cid)}.trc", trc.encode()),
            (None, f"{where}/{store.safe_name(cid)}_ik.mot", mot.encode())]


def run(derived: Path, fmt: str = "opensim", force: bool = False) -> dict:
    """Every fitted subject's model and every dynamic capture's markers and coordinates, in
    ``fmt`` (opensim); a subject or capture that fails is recorded in ``stage_failures``."""
    from functools import partial

    from pipeline.stages import runner
    if fmt not in FORMATS:
        raise ValueError(f"gaitware export {fmt}: no such format (one of {', '.join(FORMATS)})")
    derived = Path(derived).resolve()
    subjects = store.fitted_subjects(derived)
    units = [Unit(f"{sid}.osim", "models", {"model": store.sha256_file(derived / s["model_path"]),
                                             "version": EXPORT_VERSION}, partial(_model, derived, sid, s),
                  f"subject {sid}") for sid, s in sorted(subjects.items())]
    m_written, m_failed = runner.refresh_all(derived, "export_model", units, force, noun="subjects",
                                             keep={u.uid for u in units})
    s = runner.run(derived, STAGE.name, EXPORT_VERSION, {"format": fmt}, ("pelvis_pose",), STAGE.reads,
                   partial(_capture, derived), force)
    return {**s, "subjects": len(units), "subjects_written": m_written, "subjects_failed": m_failed}
