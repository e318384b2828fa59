"""OpenSim's own tools run on what `gaitware export opensim` wrote, and their results set beside
ours (issue 23); used by tests/test_osim.py and bench/bench_opensim.py. Needs ``opensim``."""
import contextlib
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from pipeline.body import human, osim
from pipeline.core import ik
from pipeline.io import opensim_files
from pipeline.io.units import length_factor

LEGS = ("hip", "knee", "ankle")


def run_ik(folder: Path, capture: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """OpenSim's InverseKinematicsTool on ``<capture>_ik_setup.xml``: (our ``_ik.mot``, OpenSim's)."""
    import opensim
    with contextlib.chdir(folder):
        opensim.InverseKinematicsTool(f"{capture}_ik_setup.xml").run()
    return (opensim_files.read_mot(folder / f"{capture}_ik.mot"),
            opensim_files.read_mot(folder / f"{capture}_opensim_ik.mot"))


def run_id(folder: Path, capture: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """OpenSim's InverseDynamicsTool on ``<capture>_id_setup.xml``: (our ``_id.sto``, OpenSim's)."""
    import opensim
    with contextlib.chdir(folder):
        opensim.InverseDynamicsTool(f"{capture}_id_setup.xml").run()
    return (opensim_files.read_mot(folder / f"{capture}_id.sto"),
            opensim_files.read_mot(folder / f"{capture}_opensim_id.sto"))


def _rms(d: np.ndarray) -> float:
    """RMS; infinite where OpenSim left a value unknown (so that no comparison passes on NaN)."""
    return float(np.sqrt(np.mean(d ** 2))) if np.isfinite(d).all() else float("inf")


def _same_times(ours: pd.DataFrame, theirs: pd.DataFrame) -> None:
    assert len(theirs) == len(ours) and np.allclose(theirs["time"], ours["time"], atol=1e-9), (
        "OpenSim's rows are not at our frames' times")


def angle_rms_deg(ours: pd.DataFrame, theirs: pd.DataFrame) -> dict:
    """Per rotational coordinate, the RMS of ours - OpenSim's, deg (the pelvis' turns modulo 360)."""
    _same_times(ours, theirs)
    out = {}
    for c in ours.columns[1:]:
        if c in osim.PELVIS[:3]:
            continue
        d = ours[c].to_numpy() - theirs[c].to_numpy()
        if c in osim.PELVIS:
            d = (d + 180.0) % 360.0 - 180.0
        out[c] = _rms(d)
    return out


START_UP_S = 0.05     # OpenSim's coordinate filter starts up over the first and last 50 ms


def stance_rms_nm_per_kg(ours: pd.DataFrame, theirs: pd.DataFrame, stability: pd.DataFrame, mass_kg: float,
                         start_up_s: float = START_UP_S) -> dict:
    """Per leg coordinate, the RMS of our torque - OpenSim's over its side's stance (``stability``'s
    ``left_down``/``right_down``), where ours is known, N m/kg; the frames within ``start_up_s``
    of either end of the capture are left out: there OpenSim's low-pass filter of the
    coordinates is starting up (on gait2354's walk, which starts in the right foot's stance, its
    hip flexion moment rises from 27 to 43 N m over the first three frames at 60 Hz where its own
    unfiltered run and ours stay at 33-46 and 37-41)."""
    _same_times(ours, theirs)
    st = stability[stability["variant"] == "as_measured"].sort_values("frame")
    t = ours["time"].to_numpy()
    inside = (t > t[0] + start_up_s - 1e-9) & (t < t[-1] - start_up_s + 1e-9)
    down = {"l": st["left_down"].to_numpy(bool) & inside, "r": st["right_down"].to_numpy(bool) & inside}
    out = {}
    for c in ours.columns[1:]:
        joint, side = c.split("_")[:2]
        if joint not in LEGS:
            continue
        a, b = ours[c].to_numpy(), theirs[c].to_numpy()
        m = np.isfinite(a) & down[side]
        if m.sum() >= 5:
            out[c] = _rms(a[m] - b[m]) / mass_kg
    return out


def pelvis_rms_per_kg(ours: pd.DataFrame, theirs: pd.DataFrame, mass_kg: float,
                      start_up_s: float = START_UP_S) -> dict:
    """Per pelvis column of an _id.sto (``pelvis_tx_force`` N ... ``pelvis_ry_moment`` N m), the
    RMS of ours - theirs over the frames where ours is known, away from the first and last
    ``start_up_s``, divided by the body mass: N/kg and N m/kg."""
    _same_times(ours, theirs)
    t = ours["time"].to_numpy()
    inside = (t > t[0] + start_up_s - 1e-9) & (t < t[-1] - start_up_s + 1e-9)
    out = {}
    for c in ours.columns[1:]:
        if c.startswith("pelvis_"):
            a, b = ours[c].to_numpy(), np.asarray(theirs[c], float)
            m = np.isfinite(a) & inside
            if m.sum() >= 5:
                out[c] = _rms(a[m] - b[m]) / mass_kg
    return out


def ik_costs(folder: Path, capture: str, ours: pd.DataFrame, theirs: pd.DataFrame, frames) -> np.ndarray:
    """(k, 2) the cost of the IK setup as OpenSim's InverseKinematicsSolver minimises it, of our
    solution and of OpenSim's at ``frames``, both evaluated by OpenSim's model: which side found
    the lower minimum. Per frame 1/2 sum_m w_m |x_m - y_m|^2 / sum_m w_m (the markers seen; m^2)
    + 1/2 sum_c w_c (q_c - v_c)^2 (Simbody's Markers and QValue goals; opensim_setup.ik_setup_xml),
    a task's value from the setup's coordinate file where it names one."""
    import xml.etree.ElementTree as ET

    import opensim
    root = ET.parse(folder / f"{capture}_ik_setup.xml").getroot()
    weights = {e.get("name"): float(e.findtext("weight")) for e in root.iter("IKMarkerTask")
               if e.findtext("apply") == "true"}
    tasks = {e.get("name"): (float(e.findtext("weight")), e.findtext("value_type"), float(e.findtext("value")))
             for e in root.iter("IKCoordinateTask") if e.findtext("apply") == "true"}
    given = root.findtext(".//coordinate_file")
    values = opensim_files.read_mot(folder / given) if given and given != "Unassigned" else None
    trc = opensim_files.read_trc(folder / root.findtext(".//marker_file"))
    col = {lab: k for k, lab in enumerate(trc.labels)}
    with contextlib.chdir(folder):
        model = opensim.Model(root.findtext(".//model_file"))
    state = model.initSystem()
    coords, markers = model.getCoordinateSet(), model.getMarkerSet()
    out = np.zeros((len(frames), 2))
    for k, i in enumerate(frames):
        for j, sol in enumerate((ours, theirs)):
            for c in sol.columns[1:]:
                v = float(sol[c].iloc[i])
                coords.get(c).setValue(state, v if c in osim.PELVIS[:3] else np.radians(v), False)
            model.realizePosition(state)
            cost = total = 0.0
            for name, w in weights.items():
                y = trc.xyz[i, col[name]]
                if np.isfinite(y).all():
                    p = markers.get(name).getLocationInGround(state)
                    cost += w * float(np.sum((np.array([p.get(0), p.get(1), p.get(2)]) - y) ** 2))
                    total += w
            cost /= 2 * total
            for c, (w, kind, v) in tasks.items():
                v = np.radians(float(values[c].iloc[i])) if kind == "from_file" else v
                cost += w * (coords.get(c).getValue(state) - v) ** 2 / 2
            out[k, j] = cost
    return out


ANALYZE = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <AnalyzeTool name="{name}">
    <model_file>{model}</model_file>
    <replace_force_set>false</replace_force_set>
    <results_directory>{out}</results_directory>
    <initial_time>{t0!r}</initial_time>
    <final_time>{t1!r}</final_time>
    <solve_for_equilibrium_for_auxiliary_states>false</solve_for_equilibrium_for_auxiliary_states>
    <AnalysisSet name="Analyses"><objects>
      <BodyKinematics name="BodyKinematics">
        <on>true</on><start_time>{t0!r}</start_time><end_time>{t1!r}</end_time><step_interval>1</step_interval>
        <in_degrees>true</in_degrees><bodies>all</bodies>
        <express_results_in_body_local_frame>false</express_results_in_body_local_frame>
      </BodyKinematics>
    </objects></AnalysisSet>
    <coordinates_file>{mot}</coordinates_file>
    <lowpass_cutoff_frequency_for_coordinates>-1</lowpass_cutoff_frequency_for_coordinates>
  </AnalyzeTool>
</OpenSimDocument>
"""


def body_kinematics_com(folder: Path, capture: str, model_file: str, out: Path) -> tuple[np.ndarray, np.ndarray]:
    """OpenSim's AnalyzeTool with BodyKinematics on our ``_ik.mot`` (results in ``out``): the
    times and the whole-body centre of mass per frame, (n, 3) in gaitware's z-up lab, m."""
    import opensim
    mot = opensim_files.read_mot(folder / f"{capture}_ik.mot")
    setup = out / f"{capture}_bk_setup.xml"
    out.mkdir(parents=True, exist_ok=True)
    setup.write_text(ANALYZE.format(name="bk", model=folder / model_file, out=out,
                                    t0=float(mot["time"].iloc[0]), t1=float(mot["time"].iloc[-1]),
                                    mot=folder / f"{capture}_ik.mot"))
    opensim.AnalyzeTool(str(setup)).run()
    pos = opensim_files.read_mot(out / "bk_BodyKinematics_pos_global.sto")   # a dot in the name would cut it
    xyz = pos[["center_of_mass_X", "center_of_mass_Y", "center_of_mass_Z"]].to_numpy()
    return pos["time"].to_numpy(), xyz @ opensim_files.Y_UP_TO_Z_UP.T


def marker_rms_m(model_file: Path, motion_file: Path, trc_file: Path) -> dict:
    """Each marker's RMS distance, m, between where OpenSim's model puts it in the motion (its
    coordinates, degrees where rotational) and where the TRC saw it, over the motion's times
    (the nearest TRC row); markers the TRC lacks are left out."""
    import opensim
    model = opensim.Model(str(model_file))
    state = model.initSystem()
    motion = opensim.TimeSeriesTable(str(motion_file))
    labels, coords, markers = list(motion.getColumnLabels()), model.getCoordinateSet(), model.getMarkerSet()
    trc = opensim_files.read_trc(Path(trc_file))
    seen = trc.xyz * length_factor(trc.units)
    names = [markers.get(i).getName() for i in range(markers.getSize()) if markers.get(i).getName() in trc.labels]
    err = {n: [] for n in names}
    for i, t in enumerate(motion.getIndependentColumn()):
        row = motion.getRowAtIndex(i)
        for j, lab in enumerate(labels):
            if coords.contains(lab):
                c = coords.get(lab)
                c.setValue(state, np.radians(row[j]) if c.getMotionType() == 1 else row[j], False)
        model.realizePosition(state)
        k = int(np.argmin(np.abs(trc.times - t)))
        for n in names:
            p = markers.get(n).getLocationInGround(state)
            err[n].append(np.linalg.norm([p.get(0), p.get(1), p.get(2)] - seen[k, trc.labels.index(n)]))
    return {n: float(np.sqrt(np.nanmean(np.square(e)))) for n, e in err.items()}


FTOL_SIMBODY = 1e7 * np.finfo(float).eps   # Simbody's LBFGSBOptimizer: factr 1e7 (L-BFGS-B's stop, times eps)


def ik_accuracy(folder: Path, capture: str) -> float:
    """The ``accuracy`` of ``<capture>_ik_setup.xml``: L-BFGS-B's projected-gradient tolerance."""
    import xml.etree.ElementTree as ET
    return float(ET.parse(folder / f"{capture}_ik_setup.xml").getroot().findtext(".//accuracy"))


def ik_problem(derived: Path, row: dict):
    """(the subject's model, joint_angles.ik_problem) of a capture (its ``captures`` row) as the
    kinematics stage posed it: asserted to have run with the default options, which the problem
    is rebuilt with."""
    from dataclasses import asdict

    from pipeline import store
    from pipeline.core import joint_angles
    from pipeline.stages import kinematics, runner
    cid, sub = row["capture_id"], store.fitted_subjects(derived)[row["subject_id"]]
    opts = joint_angles.KinematicsOptions()
    assert runner.options_of(derived, "kinematics", cid) == store.as_json(asdict(opts)), f"{cid} ran with other options"
    model = human.load_urdf(derived / sub["model_path"])
    mk = store.read(derived, "markers", row["dataset"], cid)
    return model, joint_angles.ik_problem(model, mk, float(row["point_rate_hz"]), opts,
                                          **kinematics.marker_inputs(row, sub, mk))


def lbfgsb_sweep(model, problem, ours: pd.DataFrame, accuracy: float, ftol: float = FTOL_SIMBODY) -> pd.DataFrame:
    """Our IK's cost minimised frame by frame as Simbody's Assembler tracks a motion for
    OpenSim's InverseKinematicsSolver.

    The cost is ours on ``problem`` (joint_angles.ik_problem) over twice the summed weight of
    the markers seen in the frame: the marker term is ``ik_costs``' exactly; the priors are
    divided by each frame's sum, where the export divides them by its median (the two differ in
    frames with occluded markers). The optimiser is L-BFGS-B (scipy's port of its version 3.0;
    Simbody ships 2.1, whose subspace step differs but whose stop tests are the same) with 50
    corrections, the joints within their ranges, the pelvis unbounded (not clamped in the
    ``.osim``). Each frame starts from the last one's solution; the first from ours (OpenSim's
    starts from the model's default pose). A DOF that no fitted marker moves is held at ours. A
    frame stops once a step lowers the cost by under ``ftol`` max(|f|, 1): Simbody fixes factr at
    1e7 (ftol 2.2e-9, absolute for a cost in m^2 under 1), and OpenSim's setup reaches only its
    ``accuracy``, the projected gradient's tolerance (``ik_accuracy``).

    Returns ``ours``' columns: time (s), the pelvis' position (m) and every angle (deg), as the
    ``.mot``.
    """
    data, mm = model.createData(), problem.markers
    names = [model.names[j] for j in range(2, model.njoints)]
    assert list(model.idx_qs[2:]) == list(range(7, model.nq)), "one angle per joint, in order"
    assert len(ours) == len(problem.targets), "our .mot's rows are not the problem's frames"
    cols = list(osim.PELVIS) + names
    turn = np.array([c not in osim.PELVIS[:3] for c in cols])
    given = ours[cols].to_numpy(float, copy=True)
    given[:, turn] = np.radians(given[:, turn])
    # a DOF that no fitted marker moves is not the IK's to solve (a torso held upright, arms
    # without markers): held at ours
    fitted = mm.support & (problem.weights > 0)[:, None]
    unseen = 6 + np.flatnonzero(~fitted.any(axis=0)[6:])
    lo = np.r_[[-np.inf] * 6, model.lowerPositionLimit[7:]]
    hi = np.r_[[np.inf] * 6, model.upperPositionLimit[7:]]
    mu = problem.prior[6:]

    def rotation(x):
        return Rotation.from_euler("ZXY", x[3:6]).as_matrix() @ human.R_STAND

    def cost(x, y, w):
        R = rotation(x)
        Q = np.r_[x[:3], Rotation.from_matrix(R).as_quat(), x[6:]]
        pos, J = ik.positions_and_jacobian(model, data, mm, Q)
        r = np.where((w > 0)[:, None], pos - np.nan_to_num(y), 0.0)
        wr = w[:, None] * r / w.sum()
        g = np.empty_like(x)
        g[:3] = wr.sum(axis=0)                  # the base's lab position moves every marker with it
        g[6:] = np.einsum("mk,mkv->v", wr, J[:, :, 6:]) + mu * x[6:] / w.sum()
        for k in range(3):     # each Euler angle's turn of the pelvis, in its own frame (Pinocchio's base velocity)
            e = np.zeros_like(x)
            e[3 + k] = 1e-7
            dR = R.T @ (rotation(x + e) - rotation(x - e)) / 2e-7
            g[3 + k] = np.einsum("mk,mkv,v->", wr, J[:, :, 3:6], [dR[2, 1], dR[0, 2], dR[1, 0]])
        return 0.5 * (float(w @ (r ** 2).sum(axis=1)) + float(mu @ x[6:] ** 2)) / w.sum(), g

    X = np.empty((len(problem.targets), len(cols)))
    for i in range(len(X)):
        y = problem.targets[i]
        w = problem.weights * np.isfinite(y).all(axis=1)
        start = given[0] if i == 0 else X[i - 1]
        if not w.sum() > 0:          # no fitted marker seen: the frame keeps the last one's, as ours does
            X[i] = start
            continue
        lo_i, hi_i = lo.copy(), hi.copy()
        lo_i[unseen] = hi_i[unseen] = given[i, unseen]
        X[i] = minimize(cost, np.clip(start, lo_i, hi_i), args=(y, w), jac=True, method="L-BFGS-B",
                        bounds=list(zip(lo_i, hi_i)),
                        options={"ftol": ftol, "gtol": accuracy, "maxcor": 50, "maxiter": 3000}).x
    X[:, turn] = np.degrees(X[:, turn])
    return pd.DataFrame({"time": ours["time"].to_numpy(), **dict(zip(cols, X.T))})
